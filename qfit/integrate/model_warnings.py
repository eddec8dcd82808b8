"""numpy's floating-point warnings from model code, as one qfit warning per source line.

The integrator and the dense output evaluate the model inside
:func:`watch_model_warnings`, which sets numpy's overflow, invalid-value and
division-by-zero handling to a callback (``np.errstate(call=...)``; numpy
calls it after the operation, with the frame that ran it on top of the
stack).  The callback takes the first frame outside numpy.  If a model
function called it, that is, a ``Model.eval_*`` frame of
:mod:`qfit.models.base` lies further down the stack and the frame is not that
module's own, it logs one warning on the ``qfit.model`` logger
(``qfit: warning: FILE:LINE: ...`` on the command line) naming the source
line, the model, the function and the time of the evaluation (the range of
times when a batch was evaluated together).  Each source line is reported
once per registry (a command's run, or the process).  Anything else, such
as the integrator's own arithmetic on a stage that overflowed, stays
silent: the integrator's checks report what matters of it.

Cost: nothing while no floating-point exception occurs (numpy tests its
flags after every operation in any mode but "ignore"); once one occurs,
its source line is looked up once and then found in a set.
"""

from __future__ import annotations

import logging
import os
import sys
from contextlib import contextmanager
from functools import cache

import numpy as np

log = logging.getLogger("qfit.model")

_NUMPY = os.path.dirname(np.__file__)
_KINDS = {"invalid value": "invalid value (NaN)", "divide by zero": "division by zero"}


@cache
def _evaluations() -> dict:
    """The code objects of the Model.eval_* methods -> the function they call."""
    from qfit.models.base import Model

    return {Model.eval_rhs.__code__: "rhs", Model.eval_output.__code__: "output",
            Model.eval_switch.__code__: "switch", Model.eval_jump.__code__: "jump",
            Model.eval_algebraic.__code__: _BY_NAME, Model.eval_mass_form.__code__: _BY_NAME,
            Model.eval_algebraic_jump.__code__: "jump"}


#: the function of an evaluation that names it in its argument ``what``
_BY_NAME = "by name"


class Registry:
    """The source lines already looked at: (file, line)."""

    def __init__(self):
        self.seen: set = set()


_process = Registry()
_active: Registry | None = None


@contextmanager
def watch_model_warnings(fresh: bool = False):
    """numpy floating-point warnings of model code as qfit warnings (module
    doc) inside the block.  ``fresh``: a new registry for the block (a
    command's run); else the enclosing block's, or the process's."""
    global _active
    outer = _active
    _active = Registry() if fresh else (outer or _process)
    try:
        with np.errstate(over="call", invalid="call", divide="call", call=_on_error):
            yield _active
    finally:
        _active = outer


def _on_error(kind: str, flag: int) -> None:
    try:
        _report(kind, sys._getframe(1))   # the frame that ran the operation
    except Exception:  # noqa: BLE001 - a warning must never break the computation
        pass


def _report(kind: str, frame) -> None:
    """Log the warning of the operation run by ``frame`` if model code ran it."""
    while frame is not None and frame.f_code.co_filename.startswith(_NUMPY):
        frame = frame.f_back
    if frame is None:
        return
    registry = _active or _process
    key = (frame.f_code.co_filename, frame.f_lineno)
    if key in registry.seen:
        return
    registry.seen.add(key)
    evaluations = _evaluations()
    base = next(iter(evaluations)).co_filename    # qfit.models.base's own lines
    call = None if key[0] == base else _model_call(frame, evaluations)
    if call is not None:
        log.warning(_message(kind, key, *call))


def _model_call(frame, evaluations):
    """(model, function name, t) of the Model.eval_* frame below ``frame``, or None."""
    while frame is not None:
        function = evaluations.get(frame.f_code)
        if function is not None:
            local = frame.f_locals
            if function == _BY_NAME:
                function = local.get("what", "a function")
            return local.get("self"), function, local.get("t")
        frame = frame.f_back
    return None


def _when(t) -> str:
    t = np.asarray(t, dtype=float).reshape(-1) if t is not None else np.zeros(0)
    if t.size == 0:
        return "an unknown time"
    low, high = float(t.min()), float(t.max())
    if low == high:
        return f"t = {low:.10g}"
    return f"a time in [{low:.6g}, {high:.6g}] (one of {t.size} evaluated together)"


def _message(kind, key, model, function, t) -> str:
    import linecache

    path, line = key
    shown = os.path.relpath(path)
    shown = path if shown.startswith("..") else shown
    name = getattr(model, "name", type(model).__name__)
    text = (f"{shown}:{line}: {_KINDS.get(kind, kind)} in {function}() of model {name} at "
            f"{_when(t)} (numpy floating-point warning; later ones from this line are not "
            f"shown)")
    source = linecache.getline(path, line).strip()
    return f"{text}\n    {source}" if source else text
