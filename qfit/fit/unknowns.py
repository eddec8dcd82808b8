"""The unknown record: one object per parameter, initial state, delay and
offset, from the project to the result (after lmfit's ``Parameter``).

:func:`qfit.fit.problem.build_problem` makes one :class:`Unknown` for every
row of the project's ``params`` and ``states`` blocks and for the delay and
offset of every output, fixed ones included.  The fit returns the same
records with their value and statistics filled in
(:meth:`Unknown.estimated`), and every writer, the console table, the
restart file and the figures read them.  Labels are made here and nowhere
else: a parameter or state is labelled by its name, a delay or offset by
``delay(<output>)`` / ``offset(<output>)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

#: the kinds of unknowns, in the order the results list them
KINDS = ("param", "state", "delay", "offset")


def label_of(kind: str, name: str, experiment: str | None = None) -> str:
    """The label of an unknown: its name, or ``kind(output)`` for a delay or
    offset; in a joint fit one experiment's own unknown ends in
    ``[experiment]``."""
    label = name if kind in ("param", "state") else f"{kind}({name})"
    return label if experiment is None else f"{label}[{experiment}]"


@dataclass(frozen=True)
class Unknown:
    """One parameter, initial state, delay or offset, fixed or estimated.

    Before the fit ``value`` and the interval are None; after it
    (:meth:`estimated`, :meth:`kept`) they hold the estimate and the
    statistics of :mod:`qfit.fit.stats`.  A fixed unknown keeps its start
    value; it and an unknown held at a bound have no std dev and no interval
    (NaN: the data did not determine them, and 0 would read as certainty in
    a script that uses the numbers; ``fixed`` and ``at_bound`` say why)."""

    kind: str                 # one of KINDS
    name: str                 # parameter or state name; the output's name for a delay or offset
    unit: str
    init: float
    lower: float
    upper: float
    scale: float = 1.0        # the solver's scale of this unknown
    fixed: bool = False
    sigma: float = math.inf   # prior standard deviation (inf: no prior)
    value: float | None = None        # None until the fit
    at_bound: bool = False
    identifiable: bool = True
    std: float = math.nan
    rel_std_percent: float = math.nan
    ci_lower: float | None = None
    ci_upper: float | None = None
    #: the experiment of a joint fit this unknown belongs to (None: shared, or
    #: a fit of one project)
    experiment: str | None = None

    @property
    def label(self) -> str:
        return label_of(self.kind, self.name, self.experiment)

    @property
    def key(self) -> str:
        """The result files' key of this unknown within its kind: its name,
        with ``[experiment]`` for one experiment's own unknown."""
        return self.name if self.experiment is None else f"{self.name}[{self.experiment}]"

    @property
    def output(self) -> str | None:
        """The output a delay or offset belongs to (None for parameters and states)."""
        return self.name if self.kind in ("delay", "offset") else None

    @property
    def has_prior(self) -> bool:
        return math.isfinite(self.sigma)

    def kept(self) -> Unknown:
        """This fixed unknown as a result: its start value, no statistics."""
        return replace(self, value=float(self.init), std=math.nan, rel_std_percent=math.nan,
                       ci_lower=math.nan, ci_upper=math.nan)

    def estimated(self, value: float, *, at_bound: bool, identifiable: bool, std: float,
                  rel_std_percent: float, ci_lower: float, ci_upper: float) -> Unknown:
        """This unknown with its estimate and statistics (none at a bound)."""
        if at_bound:
            std = rel_std_percent = ci_lower = ci_upper = math.nan
        return replace(self, value=float(value), at_bound=bool(at_bound),
                       identifiable=bool(identifiable), std=float(std),
                       rel_std_percent=float(rel_std_percent), ci_lower=float(ci_lower),
                       ci_upper=float(ci_upper))
