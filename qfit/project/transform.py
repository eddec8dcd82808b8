"""Line items -> typed, located :class:`Project` (one method per line kind).

Columns are typed by the block tables in :mod:`qfit.project.columns`:

* int: ``[+-]digits``;
* double: C syntax (``1``, ``-2.5``, ``.5``, ``1.``, ``3e-3``) or ``inf``,
  ``-inf`` (``inf`` switches a prior off, bounds may be infinite);
* bool: any word starting with y/Y (yes) or n/N (no), so ``y``, ``no``,
  ``Yes`` all work as in the seed's example;
* string: any word without whitespace.

Blocks: the objects of a block are numbered 0 to n-1 in any order.  The
header's count is optional, as in Listing A.1's EBNF (``signature ':'``);
a count that is given must equal the number of rows.  Each row is checked as
it is read, so a count that is exceeded (or one over MAX_OBJECTS) stops the
parse at the first surplus row instead of after the whole file.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from qfit.errors import ProjectError, shown
from qfit.project import types as t
from qfit.project.columns import (BLOCKS, BOOL, DOUBLE, GAIN, INT, KEYS, KIND_DESCRIPTION,
                                  STRING, BlockSpec)
from qfit.project.parse import HeaderLine, KeyLine, RowLine, parse_lines

# Every quantifier is followed by a character it cannot match, so a match
# attempt takes time linear in the token (a pattern like [0-9]+\.?[0-9]* is
# quadratic on a long run of digits followed by a bad character).
_INT = re.compile(r"[+-]?[0-9]+\Z")
_DOUBLE = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
_INF = re.compile(r"[+-]?inf(inity)?\Z", re.IGNORECASE)

#: digits of the largest integer a project file may hold (counts, numbers, nstop)
MAX_INT_DIGITS = 18


class NumberTooLarge(ValueError):
    """An integer token with more than MAX_INT_DIGITS digits."""


class DoubleOverflow(ValueError):
    """A finite number token beyond the range of a double (C's strtod: ERANGE)."""


#: more objects than this in one block is a typo, not a project
MAX_OBJECTS = 100_000

#: every key of a key/value pair and whether it is required: the table's keys
#: and ``residual_grid`` (its values are checked by :mod:`qfit.project.validate`)


def convert(text: str, kind: str):
    """Convert one field; raises ValueError if it is not of ``kind``
    (:class:`NumberTooLarge` for an integer of more than MAX_INT_DIGITS digits,
    :class:`DoubleOverflow` for a finite number beyond the doubles)."""
    if kind == INT:
        if _INT.match(text):
            if len(text.lstrip("+-")) > MAX_INT_DIGITS:
                raise NumberTooLarge(text)
            return int(text)
    elif kind == DOUBLE:
        if _INF.match(text):
            return float(text)
        if _DOUBLE.match(text):
            value = float(text)
            if math.isinf(value):
                raise DoubleOverflow(text)
            return value
    elif kind == BOOL:
        if text[0] in "yY":
            return True
        if text[0] in "nN":
            return False
    elif kind == STRING:
        return text
    elif kind == GAIN:
        if text in t.NAMED_GAINS:
            return t.NAMED_GAINS[text]
        return convert(text, DOUBLE)
    raise ValueError(text)


def suggest(word: str, choices) -> str:
    close = _close_matches(word, list(choices), n=1, cutoff=0.5)
    return f"; did you mean '{close[0]}'?" if close else ""


@dataclass
class _Block:
    """A block being read: its header, declared count (None: the header gives
    none, the rows count themselves) and the objects so far by number."""

    header: HeaderLine
    spec: BlockSpec
    count: int | None
    objects: dict[int, t.Row] = field(default_factory=dict)
    lines: dict[int, int] = field(default_factory=dict)     # object number -> line
    #: (whether the first row has the optional columns, its line)
    optional: tuple[bool, int] | None = None

    @property
    def name(self) -> str:
        return self.header.name.text

    @property
    def count_span(self) -> t.Span:
        return (self.header.count or self.header.name).span

    def numbering(self) -> str:
        """How the block numbers its objects, for messages."""
        if self.count is None:
            return f"a block holds at most {MAX_OBJECTS} objects"
        return f"'{self.name}: {self.count}' numbers its objects 0 to {self.count - 1}"


#: blocks whose rows are numbered by another block's objects (a geometry row
#: carries the number of its output)
_NUMBERED_BY = {"geometry": "outputs"}


class _Assembler:
    """Takes the line items as the parser reads them and builds the blocks;
    every row is checked against its block's count when it is read, so a
    count that is exceeded stops the parse at the first surplus row."""

    def __init__(self, path: Path, text: str):
        self.path = path
        self.lines = text.split("\n")
        self.blocks: dict[str, _Block] = {}
        self.keys: dict[str, KeyLine] = {}
        self.current: _Block | None = None

    def fail(self, span: t.Span, message: str) -> ProjectError:
        source = self.lines[span.line - 1] if 0 < span.line <= len(self.lines) else None
        return ProjectError(self.path, span.line, span.col, message, source, span.width)

    def take(self, item) -> None:
        """One line item, in file order."""
        if isinstance(item, HeaderLine):
            self.header(item)
        elif isinstance(item, KeyLine):
            self.key(item)
        else:
            self.row(item)

    def start_time(self, item: KeyLine) -> float:
        """The value of the ``t0`` key: a finite number."""
        token = item.value
        try:
            value = convert(token.text, DOUBLE)
        except ValueError:
            value = None
        if value is None or not math.isfinite(value):
            raise self.fail(token.span, f"t0 is the start of the horizon in the recording's "
                            f"time (s) and must be a finite number, found {shown(token.text)}")
        return value

    # -- one method per line kind -------------------------------------------
    def header(self, item: HeaderLine):
        name = item.name.text
        if name not in BLOCKS:
            raise self.fail(item.name.span, f"unknown block {shown(name + ':')}"
                            f"{suggest(name, BLOCKS)} (blocks: {', '.join(BLOCKS)})")
        canonical = "controls" if name == "cntrls" else name
        if canonical in self.blocks:
            first = self.blocks[canonical].header.name.span.line
            raise self.fail(item.name.span, f"block {shown(name + ':')} appears twice (first on "
                            f"line {first})")
        count = None if item.count is None else self._count(name, item.count)
        self.close_current()
        self.current = self.blocks[canonical] = _Block(item, BLOCKS[name], count)

    def _count(self, name: str, token) -> int:
        try:
            count = convert(token.text, INT)
        except NumberTooLarge:
            raise self.fail(token.span, f"object count of '{name}:' is too large "
                            f"(at most {MAX_OBJECTS}), found {shown(token.text)}") from None
        except ValueError:
            raise self.fail(token.span, f"object count of '{name}:' must be an integer, "
                            f"found {shown(token.text)}") from None
        if count < 0:
            raise self.fail(token.span, "object count must not be negative")
        if count > MAX_OBJECTS:
            raise self.fail(token.span, f"object count {count} of '{name}:' is too large "
                            f"(at most {MAX_OBJECTS})")
        return count

    def key(self, item: KeyLine):
        key = item.key.text
        if key not in KEYS:
            raise self.fail(item.key.span, f"unknown key {shown(key)}{suggest(key, KEYS)}"
                            f" (keys: {', '.join(KEYS)})")
        if key in self.keys:
            first = self.keys[key].key.span.line
            raise self.fail(item.key.span, f"key {shown(key)} is set twice (first on line {first})")
        self.keys[key] = item

    def row(self, item: RowLine):
        block = self.current
        if block is None:
            raise self.fail(item.fields[0].span, "object row outside of a block; start a block "
                            "with a header such as 'states: 6'")
        number = self._number(block, item)
        if number in block.objects:
            raise self.fail(item.fields[0].span, f"{block.spec.what} number {number} appears "
                            f"twice in '{block.name}:' (first on line {block.lines[number]})")
        if block.count is not None and len(block.objects) == block.count:
            # only a block numbered by another block gets here: elsewhere the
            # range check has caught the surplus row
            raise self.fail(item.fields[0].span, f"block '{block.name}:' declares "
                            f"{_objects(block.count)} but lists more")
        block.objects[number] = self._object(block, item, number)
        block.lines[number] = item.line

    # -- object numbers ------------------------------------------------------
    def _number(self, block: _Block, row: RowLine) -> int:
        """The row's object number, checked against what the block knows so far."""
        spec, fields = block.spec, row.fields
        first = fields[0]
        try:
            number = convert(first.text, INT)
        except NumberTooLarge:
            raise self.fail(first.span, f"object number {shown(first.text)} is too large: "
                            f"{block.numbering()}") from None
        except ValueError:
            hint = ""
            if len(fields) > 1 and fields[1].text.startswith(":"):
                hint = ("; a block header has the colon right after the name: "
                        f"{shown(first.text + ':')}")
            raise self.fail(first.span, f"expected the object number (an integer) at the start of "
                            f"the line, found {shown(first.text)}{hint}") from None
        other = _NUMBERED_BY.get(spec.signature)
        if other is not None:   # a block read earlier is complete
            known = self.blocks.get(other)
            self._check_reference(block, number, first.span,
                                  None if known is None else len(known.objects))
        elif not 0 <= number < (MAX_OBJECTS if block.count is None else block.count):
            rule = block.numbering() if number >= 0 else "objects are numbered from 0"
            raise self.fail(first.span, f"{spec.what} number {number} out of range: {rule}")
        return number

    def _check_reference(self, block: _Block, number: int, span: t.Span, n: int | None):
        """A geometry row's number names an output: 0 <= number < n, the number
        of outputs (``None``: not known yet, at most MAX_OBJECTS)."""
        other = _NUMBERED_BY[block.spec.signature]
        if 0 <= number < (MAX_OBJECTS if n is None else n):
            return
        what = f"{block.spec.what} {number} refers to output {number}, but"
        if number < 0:
            raise self.fail(span, f"{what} outputs are numbered from 0")
        if n is None:
            raise self.fail(span, f"{what} a block holds at most {MAX_OBJECTS} objects")
        raise self.fail(span, f"{what} '{other}:' has {n} outputs (numbered 0 to {n - 1})")

    # -- typed objects -----------------------------------------------------
    def _object(self, block: _Block, row: RowLine, number: int) -> t.Row:
        spec, fields = block.spec, row.fields
        columns = self._columns(block, row, number)
        values = {}
        spans = [("number", fields[0].span)]
        for column, tok in zip(columns, fields[1:]):
            values[column.attr] = self._field(spec, column, tok, number)
            spans.append((column.name, tok.span))
        return spec.row_type(number=number, spans=tuple(spans), **values)

    def _columns(self, block: _Block, row: RowLine, number: int):
        """The columns of ``row``: the required ones, and the optional ones
        if the row has them, which must agree with the block's first row."""
        spec, fields = block.spec, row.fields
        columns, every = spec.columns, spec.all_columns
        names = " ".join(c.name for c in columns)
        if spec.optional:
            names += f" [{' '.join(c.name for c in spec.optional)}]"
        given = len(fields) - 1
        if given < len(columns):
            missing = columns[given]
            raise self.fail(t.Span(row.line, row.end_col),
                            f"{spec.what} {number} lacks column '{missing.name}' "
                            f"({KIND_DESCRIPTION[missing.kind]}); a '{spec.signature}:' row is: "
                            f"number {names}{self._comment_hint(row, spec)}")
        if given > len(every):
            extra = fields[len(every) + 1]
            raise self.fail(extra.span, f"unexpected extra column {shown(extra.text)}; a "
                            f"'{spec.signature}:' row is: number {names}")
        if not spec.optional:
            return columns
        has_optional = given == len(every)
        if block.optional is None:
            block.optional = (has_optional, row.line)
        elif block.optional[0] != has_optional:
            which = ", ".join(f"'{c.name}'" for c in spec.optional)
            first = f"the first row of '{block.name}:' (line {block.optional[1]})"
            where = (t.Span(row.line, row.end_col) if not has_optional
                     else fields[len(columns) + 1].span)
            state = "lacks" if not has_optional else "has"
            other = "has it" if not has_optional else "does not"
            raise self.fail(where, f"{spec.what} {number} {state} the optional column "
                            f"{which} and {first} {other}: an optional column is given in "
                            "every row of a block or in none")
        return every if has_optional else columns

    def _field(self, spec: BlockSpec, column, tok, number: int):
        try:
            return convert(tok.text, column.kind)
        except NumberTooLarge:
            raise self.fail(tok.span, f"column '{column.name}' of {spec.what} {number}: the "
                            f"integer {shown(tok.text)} is too large (at most "
                            f"{MAX_INT_DIGITS} digits)") from None
        except DoubleOverflow:
            raise self.fail(tok.span, f"column '{column.name}' of {spec.what} {number}: the "
                            f"number {shown(tok.text)} is too large for a double; write inf "
                            f"for an infinite value") from None
        except ValueError:
            raise self.fail(tok.span, f"column '{column.name}' of {spec.what} {number} must be "
                            f"{KIND_DESCRIPTION[column.kind]}, found {shown(tok.text)}") from None

    def _comment_hint(self, row: RowLine, spec: BlockSpec) -> str:
        """Why a row that lacks columns may have ended early: a '*' glued to its
        last field starts a comment (a unit such as N*m)."""
        line = self.lines[row.line - 1]
        at = row.end_col - 1
        if not line.startswith("*", at):
            return ""
        glued = row.fields[-1].text + line[at:].split(None, 1)[0]
        hint = f"; '*' starts a comment, so the row ends at the '*' in {shown(glued)}"
        column = spec.columns[len(row.fields) - 2] if len(row.fields) > 1 else None
        if column is not None and column.kind == STRING:
            hint += (f": write it without '*', e.g. {shown(_without_star(glued))} (quotes do "
                     f"not help)")
        return hint

    # -- closing blocks ------------------------------------------------------
    def close_current(self) -> None:
        """Check the block just read against its count."""
        block, self.current = self.current, None
        if block is None:
            return
        if block.spec.signature in _NUMBERED_BY:
            if block.count is not None and len(block.objects) != block.count:
                raise self.fail(block.count_span, f"block '{block.name}:' declares "
                                f"{_objects(block.count)} but lists {len(block.objects)}")
            return
        n = len(block.objects) if block.count is None else block.count
        missing = _first_missing(block.objects, n)
        if not missing:
            return
        if block.count is None:
            number = min((k for k in block.objects if k >= n), key=block.lines.__getitem__)
            row = block.objects[number]
            raise self.fail(row.span("number"), f"{block.spec.what} number {number} out of range: "
                            f"the {_objects(n)} of '{block.name}:' are numbered 0 to {n - 1} "
                            f"({_missing_text(missing)})")
        raise self.fail(block.count_span, f"block '{block.name}:' declares "
                        f"{_objects(block.count)} but lists {len(block.objects)} "
                        f"({_missing_text(missing)})")

    def objects(self, canonical: str) -> tuple:
        """The block's objects ordered by number (empty if the block is absent)."""
        block = self.blocks.get(canonical)
        if block is None:
            return ()
        return tuple(block.objects[i] for i in sorted(block.objects))

    def source_fields(self, text: str) -> dict:
        """The fields of a parsed file that locate its parts in ``text``."""
        return dict(model_span=self.keys["model"].value.span,
                    key_spans=tuple((key, item.value.span) for key, item in self.keys.items()),
                    block_spans=tuple((name, block.header.name.span)
                                      for name, block in self.blocks.items()),
                    source=text)

    def check_references(self) -> None:
        """Geometry rows against the outputs, once both blocks are read."""
        for name, other in _NUMBERED_BY.items():
            block = self.blocks.get(name)
            if block is None:
                continue
            n = len(self.blocks[other].objects) if other in self.blocks else 0
            for number in sorted(block.objects, key=block.lines.__getitem__):
                self._check_reference(block, number, block.objects[number].span("number"), n)


#: missing numbers a message lists before '...'
_MISSING_SHOWN = 10


def _first_missing(objects: dict, n: int) -> list[int]:
    """Up to _MISSING_SHOWN + 1 of the numbers 0..n-1 that ``objects`` lacks."""
    missing = []
    for number in range(n):
        if number not in objects:
            missing.append(number)
            if len(missing) > _MISSING_SHOWN:
                break
    return missing


def _missing_text(missing: list[int]) -> str:
    listed = ", ".join(map(str, missing[:_MISSING_SHOWN]))
    more = ", ..." if len(missing) > _MISSING_SHOWN else ""
    return f"missing number{'s' if len(missing) > 1 else ''} {listed}{more}"


def _objects(n: int) -> str:
    return f"{n} object{'' if n == 1 else 's'}"


def _without_star(word: str) -> str:
    return ".".join(part for part in word.split("*") if part) or "-"


def _end_span(lines) -> t.Span:
    return t.Span(max(len(lines), 1), 1)


def build_project(text: str, path) -> t.Project:
    """Parse and assemble project text (no semantic checks beyond syntax)."""
    path = Path(path)
    asm = _Assembler(path, text)
    parse_lines(text, path, asm.take)
    asm.close_current()

    if "experiments" in asm.blocks:
        return _joint_file(asm, path, text)
    for key, required in KEYS.items():
        if required and key not in asm.keys:
            raise asm.fail(_end_span(asm.lines), f"missing key '{key} = ...' (the name of the "
                           f"model, a built-in name or 'file.py:ClassName')")
    for name, spec in BLOCKS.items():
        if spec.required and name not in asm.blocks:
            raise asm.fail(_end_span(asm.lines), f"missing required block '{name}:'")
    asm.check_references()

    outputs = asm.objects("outputs")
    geometry_rows = {g.number: g for g in asm.objects("geometry")}
    geometry = tuple(geometry_rows.get(i, t.Geometry(number=i)) for i in range(len(outputs)))
    if not asm.blocks["timing"].objects:
        raise asm.fail(asm.blocks["timing"].count_span,
                       "block 'timing:' needs at least one time slice (object 0)")
    objective_rows = asm.objects("objective")
    if not objective_rows:
        raise asm.fail(asm.blocks["objective"].count_span,
                       "block 'objective:' needs one objective (object 0)")
    model = asm.keys["model"].value
    grid = asm.keys.get("residual_grid")
    t0 = asm.keys.get("t0")
    integrator = asm.keys.get("integrator")
    return t.Project(
        path=path, model=model.text, timing=asm.objects("timing"), objective=objective_rows[0],
        states=asm.objects("states"), params=asm.objects("params"),
        controls=asm.objects("controls"), outputs=outputs, geometry=geometry,
        residual_grid=grid.value.text if grid else t.RESIDUAL_GRIDS[0],
        t0=asm.start_time(t0) if t0 else 0.0,
        integrator=integrator.value.text if integrator else t.INTEGRATORS[0],
        **asm.source_fields(text))


def _joint_file(asm: _Assembler, path: Path, text: str) -> t.JointFile:
    """A file with an ``experiments`` block: the model key, the shared
    parameters and the experiments; every other block or key belongs to
    the experiment files."""
    for name, block in asm.blocks.items():
        if name not in t.JOINT_BLOCKS:
            raise asm.fail(block.header.name.span, f"block '{name}:' does not belong in a joint "
                           f"project (one with 'experiments:'): it holds only the model, the "
                           f"experiments and the shared params; put '{name}:' in the "
                           f"experiment files")
    for key, item in asm.keys.items():
        if key not in t.JOINT_KEYS:
            raise asm.fail(item.key.span, f"key '{key}' does not belong in a joint project: "
                           f"each experiment file sets its own")
    if "model" not in asm.keys:
        raise asm.fail(_end_span(asm.lines), "missing key 'model = ...' (the model all the "
                       "experiments share, a built-in name or 'file.py:ClassName')")
    if "params" not in asm.blocks:
        raise asm.fail(_end_span(asm.lines), "missing block 'params:' (the parameters the "
                       "experiments share; it may be 'params: 0')")
    asm.check_references()
    experiments = asm.objects("experiments")
    if not experiments:
        raise asm.fail(asm.blocks["experiments"].count_span,
                       "block 'experiments:' needs at least one experiment (object 0)")
    model = asm.keys["model"].value
    integrator = asm.keys.get("integrator")
    return t.JointFile(
        path=path, model=model.text, params=asm.objects("params"), experiments=experiments,
        integrator=integrator.value.text if integrator else None, **asm.source_fields(text))


def _close_matches(word, choices, **options):
    import difflib  # only for error messages

    return difflib.get_close_matches(word, choices, **options)
