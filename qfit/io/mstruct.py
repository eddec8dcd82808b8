"""Plain data as a MATLAB/Octave script that builds one struct ``qfit``, and
back: the generic half of the ``.m`` result file (:mod:`qfit.io.matlab`).

Writing walks the data: a dict is a struct, one ``qfit.a.b = VALUE;`` line
per leaf, ``struct()`` when empty; a dict whose values are all dicts is a
table keyed by names (params, outputs), each entry a struct field named
after its key cleaned for MATLAB (:func:`unique_field_names`) that carries
the key itself as ``name``.  A str is a quoted string, a number or bool what
:func:`qfit.io.numbers.matlab_number` writes (None is ``[]``, undefined), a
:class:`~qfit.io.numbers.Matrix` a bracketed block of rows (``zeros(0, 0)``
when empty), a list of numbers a row vector ``[a, b]``, any other list a cell
``{...}``.

Reading (:func:`parse_struct`) inverts exactly that, with the lark grammar
``grammar/mstruct.lark``: numbers without a point or an exponent read as int
(MATLAB has only doubles; ``3.0`` is written ``3`` and compares equal), a
struct of structs that all carry a string ``name`` is a table again.

Why a grammar rather than reading the ``.yaml`` written beside the ``.m``:
the ``.m`` is a complete result on its own (names survive in ``name``), it is
the file MATLAB users keep and pass on, and ``qfit diff`` / ``qfit plot`` on
an ``.m`` should read that file, not a neighbour that may be missing or come
from another run.  The grammar is 30 lines and uses the lark the project
parser already depends on.
"""

from __future__ import annotations

import functools
import re
from pathlib import Path

from qfit.errors import QfitError
from qfit.io.numbers import Matrix, matlab_number


class StructSyntaxError(QfitError):
    """Text that is not an .m file as :func:`format_struct` writes them."""


def field_name(name: str) -> str:
    clean = re.sub(r"[^A-Za-z0-9_]", "_", name)
    if not clean or not clean[0].isalpha():
        clean = "x_" + clean
    return clean[:63]


def unique_field_names(names) -> list[str]:
    """MATLAB field names for ``names``, made distinct with _2, _3 ... where
    two names clean to the same field (``a-b`` and ``a_b``)."""
    used, out = set(), []
    for name in names:
        base = field_name(name)
        candidate, n = base, 1
        while candidate in used:
            n += 1
            candidate = f"{base[:60]}_{n}"
        used.add(candidate)
        out.append(candidate)
    return out


# ----------------------------------------------------------------------------- writing

def format_struct(data: dict, header=()) -> str:
    """``data`` as the script that builds ``qfit``, after ``%`` comment lines ``header``."""
    lines = [f"% {line}" for line in header] + ["qfit = struct();"]
    for key, value in data.items():
        _assign(lines, f"qfit.{field_name(key)}", value)
    return "\n".join(lines) + "\n"


def _assign(lines: list, target: str, value) -> None:
    if not isinstance(value, dict):
        lines.append(f"{target} = {_literal(value)};")
    elif not value:
        lines.append(f"{target} = struct();")
    elif all(isinstance(v, dict) for v in value.values()):
        for (name, entry), field in zip(value.items(), unique_field_names(value)):
            _assign(lines, f"{target}.{field}", {"name": name, **entry})
    else:
        for key, item in value.items():
            _assign(lines, f"{target}.{field_name(key)}", item)


def _literal(value) -> str:
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, Matrix):
        if not value or not value[0]:
            return "zeros(0, 0)"
        rows = ";\n    ".join(", ".join(matlab_number(v) for v in row) for row in value)
        return f"[\n    {rows}\n]"
    if isinstance(value, list):
        if value and all(isinstance(v, (int, float)) for v in value):
            return "[" + ", ".join(matlab_number(v) for v in value) + "]"
        return "{" + ", ".join(_literal(v) for v in value) + "}"
    return matlab_number(value)


# ----------------------------------------------------------------------------- reading

def _number(token) -> int | float:
    return int(token) if token.lstrip("-").isdigit() else float(token)


# the grammar's rules (and aliases) -> their value from the children
_VALUES = {
    "string": lambda items: items[0][1:-1].replace("''", "'"),
    "number": lambda items: _number(items[0]),
    "true": lambda items: True,
    "false": lambda items: False,
    "undefined": lambda items: None,
    "vector": lambda items: [_number(v) for v in items],
    "row": lambda items: [_number(v) for v in items],
    "matrix": lambda items: Matrix(items),
    "no_rows": lambda items: Matrix(),
    "no_fields": lambda items: {},
    "no_items": lambda items: [],
    "cell": lambda items: list(items),
    "assignment": lambda items: ([str(t) for t in items[:-1]], items[-1]),
}


@functools.lru_cache(maxsize=None)
def _parser():
    import lark

    import qfit.grammar

    try:
        grammar = (Path(qfit.grammar.__file__).parent / "mstruct.lark").read_text("utf-8")
    except OSError:  # an install whose package folder is not a folder (zip)
        from importlib import resources

        grammar = resources.files("qfit.grammar").joinpath("mstruct.lark").read_text("utf-8")
    values = type("Values", (lark.Transformer,),
                  {rule: staticmethod(value) for rule, value in _VALUES.items()})
    return lark.Lark(grammar, parser="lalr", transformer=values()), lark.UnexpectedInput


def parse_struct(text: str, path="<string>") -> dict:
    """The data :func:`format_struct` wrote into ``text``; a
    :class:`StructSyntaxError` naming ``path`` and the line for anything else."""
    parser, unexpected = _parser()
    try:
        assignments = parser.parse(text).children
    except unexpected as exc:
        raise StructSyntaxError(f"{path}:{exc.line}: not a qfit .m result file "
                                f"({_what(exc, text)})") from None
    root: dict = {}
    for keys, value in assignments:
        node = root
        for key in keys[:-1]:
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                raise StructSyntaxError(f"{path}: not a qfit .m result file (qfit."
                                        f"{'.'.join(keys)} set inside a value)")
        if not (value == {} and isinstance(node.get(keys[-1]), dict)):
            node[keys[-1]] = value
    return _tables(root)


def _what(exc, text: str) -> str:
    token = getattr(exc, "token", None)
    if token is not None:
        ends = {"$END": "end of file", "_NL": "end of line"}
        return f"unexpected {ends.get(token.type) or repr(str(token))}"
    return f"unexpected {text[exc.pos_in_stream:exc.pos_in_stream + 20]!r}"


def _tables(node):
    """Structs of named structs keyed by their ``name`` again, all the way down."""
    if not isinstance(node, dict):
        return node
    node = {key: _tables(value) for key, value in node.items()}
    if node and all(isinstance(v, dict) and isinstance(v.get("name"), str)
                    for v in node.values()):
        return {v.pop("name"): v for v in node.values()}
    return node
