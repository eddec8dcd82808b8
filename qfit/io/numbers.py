"""Deterministic number formatting shared by the writers, and the marker for
numeric matrices in the data they write."""

from __future__ import annotations

import math


class Matrix(list):
    """Rows of numbers (a list of lists).  The .m writer writes it as a MATLAB
    matrix, ``zeros(0, 0)`` when empty, where a plain list is a row vector or
    a cell; YAML writes it as a list."""


def matlab_number(value) -> str:
    """Shortest text that reads back to the same double; Inf/NaN as MATLAB spells them."""
    if value is None:
        return "[]"
    if isinstance(value, bool):
        return "true" if value else "false"
    x = float(value)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Inf" if x > 0 else "-Inf"
    if isinstance(value, int) or (x.is_integer() and abs(x) < 1e15):
        return str(int(x))
    return repr(x)
