"""Lark front end: project-file text -> a list of located line items.

The grammar (``grammar/qfp.lark``, installed as package data of
``qfit.grammar``) only fixes the shape of lines; :mod:`qfit.project.transform`
gives them meaning.  Lark's own errors are mapped to :class:`ProjectError`
with the offending line and a caret.

Building the LALR tables takes about 15 ms, a tenth of a small fit, so the
built parser is kept in the user cache folder (:func:`qfit.paths.user_cache_dir`)
under a name derived from the grammar text, the parser options and lark's
version (``Lark.save``/``Lark.load``, written via a temporary file and
rename).  A missing, stale or unreadable entry is rebuilt; a cache folder that
cannot be written only costs the rebuild.

Importing lark alone costs about 30 ms, a sixth of a small fit.  So the line
items of a project *file* that parsed without error are kept as well, in one
JSON entry per project path (``projects/<name>-<path digest>.json`` in the
same folder), keyed by a SHA-256 of the text, the grammar, this module's
source and lark's version.  A run on an unchanged project reads that entry
and never imports lark; any change to the text (or to qfit's parser or to
lark) misses and parses again, so the entry can only repeat what lark said.
Files that do not parse are never cached: their errors always come from lark.

Both entries are loaded only if they belong to the user and nobody else can
write them (a parser entry is a pickle, a line entry names the model file to
import); anything else, and a cache folder that cannot be named, means
parsing without the cache.
"""

from __future__ import annotations

import hashlib
import io
import os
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


def _cache_dir() -> Path | None:
    from qfit.paths import user_cache_dir

    try:
        return user_cache_dir()
    except (RuntimeError, OSError, ValueError):  # e.g. '~nosuchuser/...'
        return None


def _trusted(path: Path) -> bool:
    """Only our own entries are loaded: a parser entry is a pickle and a line
    entry names the model to import, so a file someone else could have
    written (another owner, or group/world writable) is ignored and rebuilt."""
    st = os.stat(path)
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return False
    return not st.st_mode & 0o022


PARSER_OPTIONS = {"parser": "lalr", "lexer": "contextual"}


@lru_cache(maxsize=1)
def _parser():
    import lark

    grammar = grammar_text()
    key = hashlib.sha256(repr((grammar, sorted(PARSER_OPTIONS.items()), lark.__version__))
                         .encode("utf-8")).hexdigest()[:16]
    folder = _cache_dir()
    if folder is None:
        return lark.Lark(grammar, **PARSER_OPTIONS)
    cached = folder / f"qfp-parser-{key}.lark"
    try:
        if _trusted(cached):
            with open(cached, "rb") as handle:
                return lark.Lark.load(handle)
    except Exception:  # missing, or written by another lark: rebuild
        pass
    parser = lark.Lark(grammar, **PARSER_OPTIONS)
    try:
        from qfit.atomic import write_atomic

        buffer = io.BytesIO()
        parser.save(buffer)
        write_atomic(cached, lambda handle: handle.write(buffer.getvalue()), binary=True)
    except OSError:
        pass
    return parser


def _token(tok, strip: str = "") -> Token:
    text = str(tok)
    core = text.rstrip(strip).rstrip() if strip else text
    return Token(core, Span(tok.line, tok.column, max(len(core), 1)))


LINES_FORMAT = 1


def _lines_key(text: str) -> str:
    import importlib.util

    lark_init = importlib.util.find_spec("lark").origin  # its version line, without importing it
    parts = [text.encode("utf-8", "surrogatepass"), grammar_text().encode("utf-8"),
             Path(__file__).read_bytes(), Path(lark_init).read_bytes()]
    digest = hashlib.sha256()
    for data in parts:
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()


def _lines_entry(path) -> Path | None:
    try:
        source = Path(path).resolve()
        if not source.is_file():
            return None
    except (OSError, ValueError, TypeError):
        return None
    folder = _cache_dir()
    if folder is None:
        return None
    tag = hashlib.sha256(str(source).encode("utf-8", "surrogatepass")).hexdigest()[:16]
    return folder / "projects" / f"{source.name}-{tag}.json"


def _encode(item) -> list:
    def tok(t):
        return None if t is None else [t.text, t.span.line, t.span.col, t.span.width]

    if isinstance(item, HeaderLine):
        return ["header", tok(item.name), tok(item.count)]
    if isinstance(item, KeyLine):
        return ["key", tok(item.key), tok(item.value)]
    return ["row", [tok(f) for f in item.fields], item.line, item.end_col]


def _decode(entry) -> object:
    def tok(t):
        return None if t is None else Token(str(t[0]), Span(int(t[1]), int(t[2]), int(t[3])))

    kind = entry[0]
    if kind == "header":
        return HeaderLine(tok(entry[1]), tok(entry[2]))
    if kind == "key":
        return KeyLine(tok(entry[1]), tok(entry[2]))
    if kind == "row":
        return RowLine(tuple(tok(f) for f in entry[1]), int(entry[2]), int(entry[3]))
    raise ValueError(f"unknown line kind {kind!r}")


def _cached_lines(entry: Path, key: str):
    import json

    try:
        if not _trusted(entry):
            return None
        data = json.loads(entry.read_text(encoding="utf-8"))
        if data.get("format") != LINES_FORMAT or data.get("key") != key:
            return None
        return [_decode(item) for item in data["items"]]
    except Exception:  # missing, stale, damaged: parse again
        return None


def _store_lines(entry: Path, key: str, items) -> None:
    import json

    from qfit.atomic import write_text_atomic

    text = json.dumps({"format": LINES_FORMAT, "key": key,
                       "items": [_encode(item) for item in items]}, separators=(",", ":"))
    try:
        write_text_atomic(entry, text + "\n")
    except OSError:
        pass


def parse_lines(text: str, path) -> list:
    """Parse project text into HeaderLine / KeyLine / RowLine items (from the
    line cache when the file is unchanged, see the module doc)."""
    entry = _lines_entry(path)
    if entry is None:
        return _parse_with_lark(text, path)
    try:
        key = _lines_key(text)
    except Exception:  # an install without sources (key material unreadable)
        return _parse_with_lark(text, path)
    items = _cached_lines(entry, key)
    if items is None:
        items = _parse_with_lark(text, path)
        _store_lines(entry, key, items)
    return items


def _parse_with_lark(text: str, path) -> list:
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
