"""Figures of a fit (the seed's Fig. 5.2-5.5), drawn with matplotlib without a display.

Axes-level functions draw into a given ``ax`` (or a new figure's) and return it:

* :func:`plot_fit` / :func:`plot_output` -- one output, observed (the
  measurement shifted by the estimated delay and offset, xi(t - d) + o) and
  simulated (the model output z(t)) over the horizon or a window ``(t0, t1)``;
* :func:`plot_residuals` -- the weighted residuals w (z - xi - o) / sigma of
  one output at its measurement samples, as the fit computed them
  (``FitResult.residuals``, or the ``.residuals`` file for ``qfit plot``);
* :func:`plot_correlation` -- the correlation matrix of the estimated unknowns
  as a heat map with their names;
* :func:`plot_eigenvalues` -- eigenvalues along the trajectory in the complex
  plane, coloured by time (from ``qfit eig``'s ``PROJECT.eig.yaml``, read by
  :func:`qfit.io.eigfile.read_eigenvalues`).

Figure-level functions (``figure_*``) lay those out; :func:`save_figure`
writes a figure atomically (temporary file, then rename) and
:func:`write_figures` writes the whole set, ``PROJECT.outputs.png``,
``PROJECT.residuals.png``, ``PROJECT.correlation.png`` and, with eigenvalues,
``PROJECT.eig.png``.

matplotlib is imported inside the functions, never at module import, and
only through :class:`matplotlib.figure.Figure` (no pyplot, no global backend
switch): figures are rendered by the Agg canvas whatever the environment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: colours: model output, measurement, residuals
SIMULATED, OBSERVED, RESIDUAL = "#d62728", "#1f77b4", "#2a2a2a"
FORMATS = ("png", "pdf", "svg")


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit and unit != "-" else name


def _axes(ax, figsize=(7.0, 3.0)):
    if ax is not None:
        return ax
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained").add_subplot()


def _output_index(result, output) -> int:
    names = list(result.trajectory.output_names)
    if isinstance(output, str):
        if output not in names:
            raise KeyError(f"no output '{output}' (outputs: {', '.join(names)})")
        return names.index(output)
    return int(output)


def _used(result, name: str) -> bool:
    for o in result.outputs:
        if o.name == name:
            return o.used
    return True


def plot_output(result, output=0, ax=None, window=None):
    """Observed and simulated trajectory of one output (index or name); two lines."""
    traj = result.trajectory
    i = _output_index(result, output)
    ax = _axes(ax)
    t = traj.time
    keep = slice(None)
    if window is not None:
        t0, t1 = window
        keep = (t >= t0) & (t <= t1)
    name, unit = traj.output_names[i], traj.output_units[i]
    ax.plot(t[keep], traj.observed[i][keep], color=OBSERVED, lw=1.4, label="observed")
    ax.plot(t[keep], traj.outputs[i][keep], color=SIMULATED, lw=1.0, ls="--", label="simulated")
    if window is not None:
        ax.set_xlim(*window)
    else:
        ax.set_xlim(t[0], t[-1])
    ax.set_xlabel("time [s]")
    ax.set_ylabel(_label(name, unit))
    title = name if _used(result, name) else f"{name} (not fitted)"
    if window is not None:
        title += f", {window[0]:g} .. {window[1]:g} s"
    ax.set_title(title, fontsize="medium")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="small")
    return ax


plot_fit = plot_output


def plot_residuals(residuals, ax=None, horizon=None):
    """The weighted residuals of one output (a
    :class:`qfit.fit.result.OutputResiduals`); one line (and a zero line)."""
    ax = _axes(ax)
    ax.axhline(0.0, color="0.6", lw=0.8)
    values = residuals.weighted
    ax.plot(residuals.time, values, color=RESIDUAL, lw=0.6,
            marker="." if len(residuals.time) <= 300 else None, ms=3)
    if horizon is not None:
        ax.set_xlim(*horizon)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("weighted residual")
    title = residuals.name if residuals.used else f"{residuals.name} (not fitted)"
    if len(values):
        rms = float(np.sqrt(np.mean(values ** 2)))
        title += f"   RMS {rms:.3g}, n = {len(values)}"
    ax.set_title(title, fontsize="medium")
    ax.grid(True, lw=0.4, alpha=0.5)
    return ax


def plot_correlation(result, ax=None):
    """Heat map of the correlation matrix with the unknowns' names and, up to 12
    unknowns, the values in the cells; adds a colour bar."""
    names = list(result.covariance_names)
    corr = np.asarray(result.correlation, dtype=float)
    n = len(names)
    ax = _axes(ax, figsize=(max(4.5, 0.55 * n + 2.5), max(3.8, 0.5 * n + 1.8)))
    if n == 0:
        ax.text(0.5, 0.5, "no estimated unknowns", ha="center", va="center",
                transform=ax.transAxes)
        ax.set_axis_off()
        return ax
    image = ax.imshow(corr, cmap="RdBu_r", vmin=-1.0, vmax=1.0, interpolation="nearest")
    ax.set_xticks(range(n), names, rotation=45, ha="right", rotation_mode="anchor")
    ax.set_yticks(range(n), names)
    ax.tick_params(length=0)
    if n <= 12:
        for a in range(n):
            for b in range(n):
                value = corr[a, b]
                if np.isfinite(value):
                    ax.text(b, a, f"{value:.2f}", ha="center", va="center",
                            fontsize="x-small" if n > 8 else "small",
                            color="white" if abs(value) > 0.6 else "black")
    ax.figure.colorbar(image, ax=ax, label="correlation", shrink=0.85)
    ax.set_title("parameter correlation", fontsize="medium")
    return ax


def plot_eigenvalues(eig: dict, ax=None):
    """Eigenvalues in the complex plane, coloured by time; adds a colour bar.  When
    the real parts span more than two decades the real axis is symmetric-log."""
    ax = _axes(ax, figsize=(6.0, 4.5))
    times = np.asarray(eig["times"], dtype=float)
    lam = np.asarray(eig["eigenvalues"])
    t = np.repeat(times, lam.shape[1]) if lam.ndim == 2 else times
    ax.axvline(0.0, color="0.6", lw=0.8)
    ax.axhline(0.0, color="0.6", lw=0.8)
    points = ax.scatter(lam.real.ravel(), lam.imag.ravel(), c=t, cmap="viridis", s=12,
                        marker="x", linewidths=0.8)
    ax.figure.colorbar(points, ax=ax, label="time [s]")
    ax.set_xlabel("Re λ [1/s]")
    real = np.abs(lam.real[np.isfinite(lam.real) & (lam.real != 0)])
    if real.size and real.max() > 100 * np.percentile(real, 10):
        # real parts over several decades (stiff modes): a symmetric log axis keeps the slow
        # modes near the imaginary axis apart
        ax.set_xscale("symlog", linthresh=float(np.percentile(real, 10)))
        ax.set_xlabel("Re λ [1/s] (symmetric log scale)")
    ax.set_ylabel("Im λ [1/s]")
    ax.set_title(f"eigenvalues along the trajectory ({len(times)} times)", fontsize="medium")
    ax.grid(True, lw=0.4, alpha=0.5)
    return ax


# ----------------------------------------------------------------------------- figures

def _figure(width, height):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def figure_outputs(result, windows=()):
    """One row per output: the whole horizon, then one column per window
    (shaded on the whole-horizon plot)."""
    traj = result.trajectory
    n, cols = len(traj.output_names), 1 + len(windows)
    fig = _figure(min(6.5 + 4.0 * len(windows), 20), 2.6 * max(n, 1) + 0.4)
    axes = fig.subplots(max(n, 1), cols, squeeze=False,
                        gridspec_kw={"width_ratios": [2.0] + [1.0] * len(windows)})
    for i in range(n):
        plot_output(result, i, axes[i][0])
        for j, window in enumerate(windows):
            axes[i][0].axvspan(*window, color="0.85", zorder=0)
            plot_output(result, i, axes[i][j + 1], window=window)
            axes[i][j + 1].get_legend().remove()
    fig.suptitle(f"{result.project}: observed and simulated outputs ({result.status})",
                 fontsize="large")
    return fig


def figure_residuals(result):
    residuals = result.residuals
    n = len(residuals)
    fig = _figure(7.5, 2.2 * max(n, 1) + 0.4)
    axes = fig.subplots(max(n, 1), 1, squeeze=False, sharex=True)
    horizon = (float(result.trajectory.time[0]), float(result.trajectory.time[-1]))
    for i, res in enumerate(residuals):
        plot_residuals(res, axes[i][0], horizon=horizon)
        if i < n - 1:
            axes[i][0].set_xlabel("")
    fig.suptitle(f"{result.project}: weighted residuals w (z - ξ - o) / σ", fontsize="large")
    return fig


def figure_correlation(result):
    n = len(result.covariance_names)
    fig = _figure(max(4.8, 0.55 * n + 3.0), max(4.0, 0.5 * n + 2.0))
    plot_correlation(result, fig.add_subplot())
    return fig


def figure_eigenvalues(eig: dict, title: str = ""):
    fig = _figure(6.5, 4.8)
    ax = plot_eigenvalues(eig, fig.add_subplot())
    if title:
        ax.set_title(f"{title}: {ax.get_title()}", fontsize="medium")
    return fig


def save_figure(fig, path, fmt: str = "png", dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` atomically: a temporary file in the same folder, then rename."""
    from qfit.atomic import write_atomic

    return write_atomic(path, lambda handle: fig.savefig(
        handle, format=fmt, dpi=dpi, metadata=_metadata(fmt)), binary=True)


def _metadata(fmt: str) -> dict:
    """No creation dates or version strings: the same fit gives the same file."""
    if fmt == "pdf":
        return {"CreationDate": None, "Producer": None, "Creator": "qfit"}
    if fmt == "svg":
        return {"Date": None, "Creator": "qfit"}
    if fmt == "png":
        return {"Software": "qfit"}
    return {}


def figure_paths(folder, stem: str, fmt: str = "png") -> dict[str, Path]:
    folder = Path(folder)
    return {kind: folder / f"{stem}.{kind}.{fmt}"
            for kind in ("outputs", "residuals", "correlation", "eig")}


def write_figures(result, folder, stem: str, *, windows=(), fmt: str = "png",
                  eig: dict | None = None, dpi: int = 120) -> list[Path]:
    """Write the figures of a fit (module doc); returns the paths written."""
    paths = figure_paths(folder, stem, fmt)
    written = []
    figures = [("outputs", lambda: figure_outputs(result, windows)),
               ("residuals", lambda: figure_residuals(result)),
               ("correlation", lambda: figure_correlation(result))]
    if eig is not None:
        figures.append(("eig", lambda: figure_eigenvalues(eig, result.project)))
    for kind, make in figures:
        written.append(save_figure(make(), paths[kind], fmt, dpi))
    return written


# ----------------------------------------------------------------------------- reading

def read_trajectory(path):
    """A ``.plot`` trajectory file (:mod:`qfit.io.plotfile`) as a
    :class:`qfit.fit.result.Trajectory`.  The columns are time, the states,
    the outputs and ``observed_<output>`` for each output, in that order."""
    import re

    from qfit.errors import QfitError
    from qfit.fit.result import Trajectory

    path = Path(path)
    columns = None
    try:
        with open(path, encoding="utf-8") as handle:
            for line in handle:
                if not line.startswith("#"):
                    break
                if line.startswith("# columns:"):
                    columns = re.findall(r"(\d+):(\S+?)\[([^\]]*)\]", line)
        if columns is None:
            raise QfitError(f"{path}: not a qfit trajectory file (no '# columns:' header)")
        table = np.loadtxt(path, comments="#", ndmin=2)
    except FileNotFoundError:
        raise QfitError(f"{path}: trajectory file not found; run the fit first") from None
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise QfitError(f"{path}: cannot read the trajectory file: {exc}") from None
    names = [c[1] for c in columns]
    units = [c[2] for c in columns]
    if table.shape[1] != len(names) or not names or names[0] != "time":
        raise QfitError(f"{path}: the trajectory's columns do not match its header")
    n = len(names) - 1
    n_out = 0
    for k in range(n // 2, 0, -1):  # the last k columns are observed_<the k before them>
        if names[-k:] == [f"observed_{m}" for m in names[-2 * k:-k]]:
            n_out = k
            break
    n_states = n - 2 * n_out
    data = table.T
    return Trajectory(
        time=data[0], states=data[1:1 + n_states],
        outputs=data[1 + n_states:1 + n_states + n_out], observed=data[1 + n_states + n_out:],
        state_names=tuple(names[1:1 + n_states]), state_units=tuple(units[1:1 + n_states]),
        output_names=tuple(names[1 + n_states:1 + n_states + n_out]),
        output_units=tuple(units[1 + n_states:1 + n_states + n_out]))
