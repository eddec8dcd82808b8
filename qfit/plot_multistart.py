"""The waterfall plot of a multistart: the final objectives of all starts, sorted.

It reads the content of ``PROJECT.multistart.yaml``
(:meth:`qfit.analysis.multistart.Multistart.file_data`), so it can be drawn
again from the file.  The starts whose fit finished are ranked by objective f
(ties by start index) and drawn at height f − f_best + 1 on a log axis: the
best optimum lies on 10⁰, and since f = ½ χ², a step of the staircase reads
directly as the χ² penalty of that optimum (Δf ≳ 2 is significant at the
usual levels).  Each optimum's members have one colour and a label with its
objective and frequency; fits that did not converge are hollow grey circles;
the number of failed starts is in the title.  Drawn with matplotlib's Agg
canvas, as :mod:`qfit.plot` draws.
"""

from __future__ import annotations

import math

#: distinct colours for the first optima; later ones are grey
OPTIMUM_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple",
                   "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
LABELLED_OPTIMA = len(OPTIMUM_COLOURS)


def _ranked(starts: list) -> list:
    finished = [s for s in starts if s.get("objective") is not None
                and math.isfinite(s["objective"])]
    return sorted(finished, key=lambda s: (s["objective"], s["start"]))


def plot_waterfall(data: dict, ax=None):
    """The waterfall of a multistart (module doc) into ``ax``; returns the Axes."""
    if ax is None:
        from matplotlib.figure import Figure

        ax = Figure(figsize=(7, 4.2)).add_subplot()
    ranked = _ranked(data.get("starts") or [])
    optima = {o["optimum"]: o for o in data.get("optima") or []}
    best = min((s["objective"] for s in ranked), default=0.0)
    best = optima[1]["objective"] if 1 in optima else best
    for number in sorted(optima)[:LABELLED_OPTIMA] + ["rest", None]:
        rank, height = _points(ranked, best, number)
        if not rank:
            continue
        if number is None:
            ax.plot(rank, height, "o", mfc="none", mec="0.5", ms=6, label="not converged")
            continue
        colour = "0.6" if number == "rest" else OPTIMUM_COLOURS[number - 1]
        label = (f"{len(rank)} more in other optima" if number == "rest" else
                 f"optimum {number}: f = {optima[number]['objective']:.6g}, "
                 f"{optima[number]['frequency']}×")
        ax.plot(rank, height, "o", color=colour, ms=6, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("start, ranked by final objective")
    ax.set_ylabel("objective − best + 1")
    if ranked:
        from matplotlib.ticker import MaxNLocator

        ax.set_xlim(0.3, len(ranked) + 0.7)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        # sorted objectives rise to the right: the lower right corner stays free
        ax.legend(loc="lower right", fontsize="small", framealpha=0.9)
    failed = data.get("failed", 0)
    ax.set_title(f"multistart of {data.get('project', '')}: {data.get('n_starts', 0)} starts, "
                 f"{len(optima)} optima" + (f", {failed} failed" if failed else ""),
                 fontsize="medium")
    ax.grid(True, which="major", alpha=0.3)
    return ax


def _points(ranked: list, best: float, number) -> tuple[list, list]:
    """Rank (1-based) and height of the starts in optimum ``number``
    ('rest': beyond the labelled ones; None: not converged)."""
    def belongs(s):
        optimum = s.get("optimum")
        if number == "rest":
            return optimum is not None and optimum > LABELLED_OPTIMA
        return optimum == number

    rank = [k + 1 for k, s in enumerate(ranked) if belongs(s)]
    height = [max(ranked[k - 1]["objective"] - best, 0.0) + 1.0 for k in rank]
    return rank, height


def write_waterfall(data: dict, path, fmt: str = "png"):
    """Draw the waterfall and save it atomically to ``path``; returns the path."""
    from qfit.plot import save_figure

    ax = plot_waterfall(data)
    ax.figure.tight_layout()
    return save_figure(ax.figure, path, fmt)
