"""The figure of ``PROJECT.profile.yaml`` (:mod:`qfit.analysis.profile`):
one panel per unknown with the profile P = 2 (objective - optimum) / s² over
the unknown's value (points whose fit did not converge hollow), the
threshold t², the linearised parabola ((value - estimate) / std)² and both
intervals (linearised dashed, profile solid; an open side of the profile
interval is not drawn).  Drawn from the document alone, so ``qfit plot``
draws it as ``qfit profile`` does.  matplotlib only through
:class:`matplotlib.figure.Figure` (the Agg canvas), as :mod:`qfit.plot`.
"""

from __future__ import annotations

import math

import numpy as np

PROFILE, PARABOLA, THRESHOLD, LINEAR = "#1f77b4", "#7f7f7f", "#d62728", "#555555"
#: panels per row
COLUMNS = 4


def figure_profiles(document: dict, title: str = ""):
    from matplotlib.figure import Figure

    unknowns = document["unknowns"]
    n = max(1, len(unknowns))
    columns = min(COLUMNS, n)
    rows = math.ceil(n / columns)
    fig = Figure(figsize=(3.2 * columns + 0.4, 2.7 * rows + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, columns, squeeze=False)).ravel()
    threshold = float(document["threshold"]["quantile"]) ** 2
    for ax, (label, entry) in zip(axes, unknowns.items()):
        plot_profile(ax, label, entry, document, threshold)
    for ax in axes[len(unknowns):]:
        ax.set_visible(False)
    level = 100 * float(document["level"])
    fig.suptitle(f"{title + ': ' if title else ''}profiles at {level:g}% (threshold red, "
                 f"linearised parabola grey)", fontsize="medium")
    return fig


def plot_profile(ax, label: str, entry: dict, document: dict, threshold: float):
    scale = float(document["threshold"]["variance_scale"])
    optimum = float(document["objective"])
    values = np.array([pt["value"] for pt in entry["points"]], dtype=float)
    profile = np.array([2.0 * (pt["objective"] - optimum) / scale for pt in entry["points"]])
    converged = np.array([bool(pt["converged"]) for pt in entry["points"]])
    ax.plot(values, profile, "-", color=PROFILE, lw=1.4)
    ax.plot(values[converged], profile[converged], "o", color=PROFILE, ms=3.5)
    ax.plot(values[~converged], profile[~converged], "o", mfc="none", color=PROFILE, ms=4)
    value, std = float(entry["value"]), float(entry["std"])
    if math.isfinite(std) and std > 0 and values.size > 1:
        grid = np.linspace(values.min(), values.max(), 200)
        ax.plot(grid, ((grid - value) / std) ** 2, "--", color=PARABOLA, lw=1.0)
    ax.axhline(threshold, color=THRESHOLD, lw=1.0)
    for limit in entry["linear_interval"]:
        if math.isfinite(limit):
            ax.axvline(limit, color=LINEAR, lw=0.8, ls=":")
    for limit in entry["profile_interval"]:
        if math.isfinite(limit):
            ax.axvline(limit, color=PROFILE, lw=0.9)
    ax.set_ylim(-0.05 * threshold, max(1.5 * threshold, float(np.nanmax(profile, initial=0))
                                       if profile.size else 1.5 * threshold) * 1.05)
    unit = f" [{entry['unit']}]" if entry.get("unit") not in (None, "", "-") else ""
    ax.set_xlabel(f"{label}{unit}", fontsize="small")
    ax.set_ylabel("2 Δobjective / s²", fontsize="small")
    ax.tick_params(labelsize="x-small")
    verdict = ("structurally non-identifiable" if entry["structurally_non_identifiable"]
               else "practically non-identifiable" if entry["practically_non_identifiable"]
               else "")
    if verdict:
        ax.set_title(verdict, fontsize="x-small", color=THRESHOLD)
    return ax


def write_profile_figure(path, document: dict, title: str = "", dpi: int = 120,
                         fmt: str = "png"):
    """Draw and write the figure atomically (:func:`qfit.plot.save_figure`)."""
    from qfit.plot import save_figure

    return save_figure(figure_profiles(document, title), path, fmt, dpi)


def read_profile(path) -> dict:
    """A ``PROJECT.profile.yaml`` document (a QfitError if it is none)."""
    import yaml

    from qfit.errors import QfitError

    try:
        data = yaml.safe_load(open(path, encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise QfitError(f"{path}: cannot read the profiles ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != "qfit-profile-1":
        raise QfitError(f"{path}: not a qfit profile file")
    return data
