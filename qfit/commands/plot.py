"""``qfit plot project.qfp``: figures of the last fit, without refitting.

Reads the fit's results beside the project (or in ``-o DIR``): the
trajectory ``PROJECT.plot`` and the summary ``PROJECT.yaml`` (or, if there is
none, ``PROJECT.m``), plus ``PROJECT.eig.yaml`` when ``qfit eig`` has run
since the fit (an older one describes an earlier fit: a warning, no figure).
The project file gives names, units, sigma and curvature factors; the
measurement files (through the data cache) give the weighted residuals at
the samples.  Writes ``PROJECT.outputs.png``, ``PROJECT.residuals.png``,
``PROJECT.correlation.png`` and ``PROJECT.eig.png`` (see :mod:`qfit.plot`).

The fit's ``--plot`` option uses the same code (:func:`plot_after_fit`).
matplotlib is imported only when figures are drawn.
"""

from __future__ import annotations

import logging
from pathlib import Path

from qfit.errors import OptionError

HELP = "draw the figures of the last fit (outputs, zoom windows, residuals, correlation, " \
       "eigenvalues)"

FORMATS = ("png", "pdf", "svg")
log = logging.getLogger("qfit")


def window(text: str) -> tuple[float, float]:
    """``t0:t1`` -> (t0, t1) with t0 < t1."""
    import argparse

    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        t0, t1 = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"window must be T0:T1 (seconds), got '{text}'") \
            from None
    import math

    if not (math.isfinite(t0) and math.isfinite(t1)):
        raise argparse.ArgumentTypeError(f"window {text}: T0 and T1 must be finite")
    if not t0 < t1:
        raise argparse.ArgumentTypeError(f"window {text}: T0 must be less than T1")
    return t0, t1


def dpi(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: '{text}'") from None
    if not 10 <= value <= 2400:
        raise argparse.ArgumentTypeError(f"--dpi must lie in 10..2400, got {value}")
    return value


def add_plot_options(parser, for_fit: bool = False) -> None:
    """The figure options, shared by ``qfit plot`` and ``qfit fit --plot``."""
    if for_fit:
        parser.add_argument("--plot", action="store_true",
                            help="after the fit, draw its figures beside the results (as "
                            "'qfit plot'); --window and --format imply --plot")
    parser.add_argument("--window", type=window, action="append", default=[], metavar="T0:T1",
                        help="also plot the outputs zoomed to T0..T1 seconds (repeatable)")
    parser.add_argument("--format", dest="plot_format", choices=FORMATS, default=None,
                        help="figure file format (default png)")
    if not for_fit:
        parser.add_argument("--dpi", type=dpi, default=120, help="resolution of PNG figures "
                            "(default 120)")


def add_arguments(parser) -> None:
    parser.add_argument("-o", "--output-dir", metavar="DIR",
                        help="the folder of the fit's results, where the figures go too "
                        "(default: beside the project file)")
    add_plot_options(parser)


def wants_plot(args) -> bool:
    return bool(getattr(args, "plot", False) or getattr(args, "window", None)
                or getattr(args, "plot_format", None))


def _series(project, force: bool):
    """Measurements per output (None where a file cannot be read: the residual
    plot then falls back to the trajectory)."""
    from qfit.data import load_series
    from qfit.errors import QfitError

    out = []
    for row in project.outputs:
        try:
            out.append(load_series(project.resolve(row.file), row.sample_time, row.smooth,
                                   force=force))
        except (OSError, QfitError) as exc:
            log.warning(f"output '{row.name}': residuals from the trajectory ({exc})")
            out.append(None)
    return out


def _eig(folder: Path, stem: str, results: Path):
    """The eigenvalues of ``qfit eig`` if they are not older than the fit
    ``results`` (an older file describes an earlier fit or start)."""
    from qfit.plot import read_eigenvalues

    path = folder / f"{stem}.eig.yaml"
    if not path.is_file():
        return None
    if path.stat().st_mtime_ns < results.stat().st_mtime_ns:
        log.warning(f"{path} is older than the fit results {results.name}; eigenvalues not "
                    f"plotted (run 'qfit eig --from-fit' again)")
        return None
    return read_eigenvalues(path)


def _check_windows(windows, trajectory) -> None:
    t0, t1 = float(trajectory.time[0]), float(trajectory.time[-1])
    for a, b in windows:
        if b <= t0 or a >= t1:
            raise OptionError(f"--window {a:g}:{b:g} lies outside the horizon "
                              f"{t0:g} .. {t1:g} s")


def plot_after_fit(args, result, project, bound, paths) -> list[Path]:
    """Figures of a fit that has just run (``qfit fit --plot``)."""
    from qfit.plot import write_figures

    folder = paths["m"].parent
    stem = paths["m"].stem
    windows = []
    for w in args.window:  # the results are written already: skip a bad window, don't fail
        try:
            _check_windows([w], result.trajectory)
            windows.append(w)
        except OptionError as exc:
            log.warning(f"{exc}; not plotted")
    return write_figures(result, folder, stem, project=project, series=list(bound.outputs),
                         windows=windows, fmt=args.plot_format or "png",
                         eig=_eig(folder, stem, paths["m"]))


def run(args, progress_factory):
    from qfit.io.paths import result_paths
    from qfit.io.summary import read_summary, result_from_summary
    from qfit.project import load_project

    project_path = Path(args.project)
    project = load_project(project_path, check_files=False)
    paths = result_paths(project_path, args.output_dir)
    folder, stem = paths["m"].parent, paths["m"].stem
    summary_path = folder / f"{stem}.yaml"
    if not summary_path.is_file():
        summary_path = paths["m"]
    if not summary_path.is_file() or not paths["plot"].is_file():
        raise OptionError(f"no results of a fit in {folder} ({stem}.yaml or {stem}.m, and "
                          f"{stem}.plot); run 'qfit {project_path}' first")
    from qfit.plot import read_trajectory, write_figures

    trajectory = read_trajectory(paths["plot"])
    result = result_from_summary(read_summary(summary_path), trajectory, summary_path)
    _check_windows(args.window, trajectory)
    written = write_figures(result, folder, stem, project=project,
                            series=_series(project, args.force), windows=args.window,
                            fmt=args.plot_format or "png", eig=_eig(folder, stem, summary_path),
                            dpi=args.dpi)
    return 0, "wrote " + ", ".join(str(p) for p in written)
