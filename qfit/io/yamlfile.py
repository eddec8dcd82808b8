"""YAML result files (``PROJECT.yaml``, ``PROJECT.eig.yaml``) through PyYAML.

The documents hold dicts, lists (:class:`qfit.io.numbers.Matrix` too), str,
bool, int, float and None.  Mappings are written in block style, except a
mapping that is a list item, which is one flow line (``- {kind: real, ...}``);
a list is one flow line (``[a, b]``) unless an item is a list or a mapping,
or it is a :class:`Lines` (sentences such as warnings), then a block of
items.  Keys keep their order, nothing is folded however long the line,
unicode is written as is, no anchors.  Floats are PyYAML's
``SafeRepresenter`` text, the shortest that reads back to the same double
(``repr``; ``1.0e-08`` with the ``.0`` the YAML 1.1 float needs; ``.inf``,
``-.inf``, ``.nan``), or ``float_format % x`` for finite ``x`` when given.

The C emitter (``CSafeDumper``, libyaml) is used when PyYAML has it;
``indent_sequences`` (block lists indented under their key, as the eig file
has them) needs the Python emitter, whose indentation can be overridden.
Both write the same bytes for these documents except for strings that
neither the qfp grammar nor the fit produces in names or units: libyaml
escapes characters beyond U+FFFF (``"\\U0001F600"``) and writes an empty or
``\\r``-containing key or one of 123+ characters differently.
"""

from __future__ import annotations

import functools
import math

from qfit.io.numbers import Matrix

_NEVER_FOLD = 2 ** 31 - 1   # the largest width libyaml takes (a C int)


class Lines(list):
    """A list of sentences: written one item per line, readable in a diff."""


@functools.lru_cache(maxsize=None)
def _dumper(float_format: str | None, indent_sequences: bool):
    import yaml

    if indent_sequences:
        base = yaml.SafeDumper
    else:
        base = getattr(yaml, "CSafeDumper", yaml.SafeDumper)

    class Dumper(base):
        def ignore_aliases(self, data):
            return True

        if indent_sequences:
            def increase_indent(self, flow=False, indentless=False):
                return super().increase_indent(flow, False)

    def represent_list(dumper, data):
        flow = not isinstance(data, Lines) and not any(isinstance(v, (list, dict)) for v in data)
        node = dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)
        for item in node.value:
            if isinstance(item, yaml.MappingNode):
                item.flow_style = True
        return node

    def represent_dict(dumper, data):
        return dumper.represent_mapping("tag:yaml.org,2002:map", data.items(), flow_style=False)

    Dumper.add_representer(list, represent_list)
    Dumper.add_representer(Matrix, represent_list)
    Dumper.add_representer(Lines, represent_list)
    Dumper.add_representer(dict, represent_dict)
    if float_format is not None:
        def represent_float(dumper, value):
            if not math.isfinite(value):
                return dumper.represent_float(value)
            return dumper.represent_scalar("tag:yaml.org,2002:float", float_format % value)

        Dumper.add_representer(float, represent_float)
    return Dumper


def dump_yaml(data, float_format: str | None = None, indent_sequences: bool = False) -> str:
    """``data`` as YAML text in the style of the module doc."""
    import yaml

    return yaml.dump(data, Dumper=_dumper(float_format, indent_sequences), sort_keys=False,
                     allow_unicode=True, width=_NEVER_FOLD)


def format_yaml(header: str, data, **style) -> str:
    """A comment line ``# header``, then ``data`` (:func:`dump_yaml` with ``style``)."""
    return f"# {header}\n" + dump_yaml(data, **style)


def write_yaml(path, header: str, data, **style):
    from qfit.atomic import write_text_atomic

    return write_text_atomic(path, format_yaml(header, data, **style))
