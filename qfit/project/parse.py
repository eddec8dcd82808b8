"""Lark front end: project-file text -> a list of located line items.

The grammar (``grammar/qfp.lark``, installed as package data of
``qfit.grammar``) only fixes the shape of lines; :mod:`qfit.project.transform`
gives them meaning.  Lark's own errors are mapped to :class:`ProjectError`
with the offending line and a caret.

The LALR tables are built once and kept by lark itself (``Lark(cache=path)``)
in ``qfp-parser.lark-cache`` in the user cache folder
(:func:`qfit.paths.user_cache_dir`).  Lark keys the entry by the grammar, the
parser options, its own version and Python's, and rebuilds and rewrites an
entry that is missing, stale or damaged; a folder that cannot be created or
written only costs the rebuild.  The entry is a pickle, so it is kept in the
user's own folder, not at lark's default (``cache=True``: a predictable name in
the shared temporary folder), and never beside the package, which may be
installed read-only.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from qfit.errors import ProjectError
from qfit.project.types import Span


@dataclass(frozen=True)
class Token:
    text: str
    span: Span


@dataclass(frozen=True)
class HeaderLine:
    name: Token          # without the colon
    count: Token | None


@dataclass(frozen=True)
class KeyLine:
    key: Token           # without the '='
    value: Token


@dataclass(frozen=True)
class RowLine:
    fields: tuple[Token, ...]
    line: int
    end_col: int         # column just after the last field


def grammar_text() -> str:
    # the package's folder first, not importlib.resources: that import alone
    # costs 10 ms; resources for installs where the folder is not a folder (zip)
    import qfit.grammar

    try:
        return (Path(qfit.grammar.__file__).parent / "qfp.lark").read_text(encoding="utf-8")
    except OSError:
        from importlib import resources

        return resources.files("qfit.grammar").joinpath("qfp.lark").read_text(encoding="utf-8")


PARSER_OPTIONS = {"parser": "lalr", "lexer": "contextual"}
CACHE_NAME = "qfp-parser.lark-cache"


def _cache_file() -> str | bool:
    """The path lark keeps the built parser in, or False for no cache."""
    from qfit.paths import user_cache_dir

    try:
        folder = user_cache_dir()
        folder.mkdir(parents=True, exist_ok=True)
    except (RuntimeError, OSError, ValueError):  # '~nosuchuser/...', a file in the way
        return False
    return str(folder / CACHE_NAME)


@lru_cache(maxsize=1)
def _parser():
    import lark

    return lark.Lark(grammar_text(), cache=_cache_file(), **PARSER_OPTIONS)


def _token(tok, strip: str = "") -> Token:
    text = str(tok)
    core = text.rstrip(strip).rstrip() if strip else text
    return Token(core, Span(tok.line, tok.column, max(len(core), 1)))


def parse_lines(text: str, path) -> list:
    """Parse project text into HeaderLine / KeyLine / RowLine items."""
    from lark import Transformer
    from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken

    class _Lines(Transformer):
        def start(self, items):
            return list(items)

        def block_header(self, items):
            name = _token(items[0], ":")
            return HeaderLine(name, _token(items[1]) if len(items) > 1 else None)

        def key_value(self, items):
            return KeyLine(_token(items[0], "="), _token(items[1]))

        def object_row(self, items):
            fields = tuple(_token(tok) for tok in items)
            return RowLine(fields, items[0].line, items[-1].end_column)

    if not text.endswith("\n"):
        text += "\n"
    lines = text.split("\n")

    def fail(line, col, message, width=1):
        source = lines[line - 1] if 0 < line <= len(lines) else None
        return ProjectError(path, line, col, message, source, width)

    if "\r" in text and "\n" not in text[:-1]:
        # old Mac line ends: to lark the whole file is one line
        col = text.index("\r") + 1
        raise ProjectError(path, 1, col, "the lines end in a lone CR (carriage return); qfit "
                           "reads LF or CR LF line ends: convert the file (e.g. 'mac2unix')",
                           text[:col - 1], 1)
    try:
        tree = _parser().parse(text)
    except UnexpectedToken as exc:
        tok = exc.token
        if tok.type == "_NL" or tok.type == "$END":
            line = exc.line if exc.line and exc.line > 0 else len(lines)
            raise fail(line, max(exc.column, 1), _missing_message(lines[line - 1])) from None
        raise fail(tok.line, tok.column, _unexpected_message(str(tok), lines[tok.line - 1]),
                   len(str(tok))) from None
    except UnexpectedCharacters as exc:
        raise fail(exc.line, exc.column, f"unexpected character {text[exc.pos_in_stream]!r}") from None
    except UnexpectedInput as exc:  # pragma: no cover - other lark errors
        raise fail(getattr(exc, "line", 1), getattr(exc, "column", 1), str(exc)) from None
    return _Lines().transform(tree)


def _code_part(line: str) -> str:
    return line.split("*", 1)[0].strip()


def _missing_message(line: str) -> str:
    code = _code_part(line)
    if code.endswith("="):
        return f"missing value after '{code}'; write 'key = value'"
    return "unexpected end of line"


def _unexpected_message(token: str, line: str) -> str:
    code = _code_part(line)
    head = code.split()[0] if code.split() else ""
    if head.endswith(":"):
        return (f"unexpected {token!r} after the block header; a header is "
                f"'name: count', e.g. 'states: 6'")
    if "=" in head or (len(code.split()) > 1 and code.split()[1].startswith("=")):
        return (f"unexpected {token!r}: a key takes one value without whitespace, "
                f"'key = value'")
    return f"unexpected {token!r}"
