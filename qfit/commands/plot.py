"""``qfit plot project.qfp``: figures of the last fit, without refitting.

Reads the fit's results beside the project (or in ``-o DIR``): the
trajectory ``PROJECT.plot``, the residuals ``PROJECT.residuals`` and the
summary ``PROJECT.yaml`` (or, if there is none, ``PROJECT.m``), plus
``PROJECT.eig.yaml`` when ``qfit eig`` has run since the fit and
``PROJECT.profile.yaml`` when ``qfit profile`` has (an older one describes
an earlier fit: a warning, no figure).  The control inputs, which
no result file holds, come from the project's control data files, loaded as
the fit loads them (a project or file that cannot be read: a warning, no
control panel).  Nothing is recomputed: the residual figure shows the
residuals the fit computed.  Writes ``PROJECT.outputs-1.png``, ``-2``, ...,
``PROJECT.residuals-1.png``, ..., ``PROJECT.correlation.png`` and
``PROJECT.eig.png``, or with ``--format pdf`` one multi-page
``PROJECT.outputs.pdf`` and ``PROJECT.residuals.pdf`` (see :mod:`qfit.plot`).
For a joint project each experiment gets its own set,
``PROJECT.<experiment>.outputs-1.png`` ..., from its ``PROJECT.<experiment>.plot``.

The fit's ``--plot`` option uses the same code (:func:`plot_after_fit`).
matplotlib is imported only when figures are drawn.
"""

from __future__ import annotations

import logging
from pathlib import Path

from qfit.commands import options
from qfit.errors import OptionError, QfitError

HELP = "draw the figures of the last fit (outputs with control inputs, zoom windows, " \
       "residuals, correlation, eigenvalues)"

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


def parents() -> list:
    return [options.project(),
            options.output_dir("the folder of the fit's results, where the figures go too "
                               "(default: beside the project file)")]


def add_arguments(parser) -> None:
    add_plot_options(parser)


def wants_plot(args) -> bool:
    return bool(getattr(args, "plot", False) or getattr(args, "window", None)
                or getattr(args, "plot_format", None))


def _eig(folder: Path, stem: str, results: Path):
    """The eigenvalues of ``qfit eig`` if they are not older than the fit
    ``results`` (an older file describes an earlier fit or start)."""
    from qfit.io.eigfile import read_eigenvalues

    path = folder / f"{stem}.eig.yaml"
    if not path.is_file():
        return None
    if path.stat().st_mtime_ns < results.stat().st_mtime_ns:
        log.warning(f"{path} is older than the fit results {results.name}; eigenvalues not "
                    f"plotted (run 'qfit eig --from-fit' again)")
        return None
    return read_eigenvalues(path)


def read_controls(project_path):
    """The project's control inputs as :class:`qfit.plot.ControlSignal`; none,
    with a warning, if the project or its control files cannot be read."""
    from qfit import api
    from qfit.plot import ControlSignal

    try:
        if not api.load_project(project_path, check_files=False).controls:
            return ()
        bound = api.bind(project_path, simulation=True)
    except QfitError as exc:
        log.warning(f"control inputs not plotted: {exc}")
        return ()
    return tuple(ControlSignal(row.name, row.unit, series.times(), series.values)
                 for row, series in zip(bound.project.controls, bound.controls))


def _check_windows(windows, trajectory) -> None:
    t0, t1 = float(trajectory.time[0]), float(trajectory.time[-1])
    for a, b in windows:
        if b <= t0 or a >= t1:
            raise OptionError(f"--window {a:g}:{b:g} lies outside the horizon "
                              f"{t0:g} .. {t1:g} s")


def plot_after_fit(args, result, paths) -> list[Path]:
    """Figures of a fit that has just run (``qfit fit --plot``); for a joint
    fit one set per experiment, ``PROJECT.<experiment>.outputs-1.png`` ..."""
    from qfit.plot import write_figures

    folder = paths["m"].parent
    stem = paths["m"].stem
    written = []
    for own, own_stem, project in _views(result, stem, Path(args.project)):
        windows = []
        for w in args.window:  # the results are written already: skip a bad window, don't fail
            try:
                _check_windows([w], own.trajectory)
                windows.append(w)
            except OptionError as exc:
                log.warning(f"{exc}; not plotted")
        written += write_figures(own, folder, own_stem, windows=windows,
                                 fmt=args.plot_format or "png",
                                 eig=_eig(folder, own_stem, paths["m"]),
                                 controls=read_controls(project))
    return written


def _views(result, stem: str, project_path: Path):
    """(result, file stem, project file) of each figure set: the fit's own,
    or one per experiment of a joint fit (its trajectory, residuals and
    norms, the joint unknowns)."""
    if not result.experiments:
        return [(result, stem, project_path)]
    return [(result.experiment_result(part.name), f"{stem}.{part.name}",
             project_path.parent / part.project) for part in result.experiments]


def _experiment_residuals(residuals, name: str) -> tuple:
    """The residuals ``output[name]`` of a joint fit's file, named ``output``."""
    from dataclasses import replace

    suffix = f"[{name}]"
    return tuple(replace(r, name=r.name[:-len(suffix)]) for r in residuals
                 if r.name.endswith(suffix))


def run(args, progress_factory):
    from dataclasses import replace

    from qfit.io.paths import result_paths
    from qfit.io.residuals import ResidualFileError, read_residuals
    from qfit.io.summary import read_summary, result_from_summary

    project_path = Path(args.project)
    names = _experiment_names(project_path)
    paths = result_paths(project_path, args.output_dir, names)
    folder, stem = paths["m"].parent, paths["m"].stem
    summary_path = paths["yaml"] if paths["yaml"].is_file() else paths["m"]
    plots = [path for key, path in paths.items() if key.partition(":")[0] == "plot"]
    needed = (summary_path, *plots, paths["residuals"])
    if not all(p.is_file() for p in needed):
        shown = ", ".join(p.name for p in plots)
        raise OptionError(f"no results of a fit in {folder} ({stem}.yaml or {stem}.m, "
                          f"{shown} and {stem}.residuals); run 'qfit {project_path}' first")
    from qfit.io.runid import check_result_set

    check_result_set(paths, f"run 'qfit {project_path}' again")
    from qfit.plot import read_trajectory, write_figures

    result = result_from_summary(read_summary(summary_path), None, summary_path)
    try:
        residuals = read_residuals(paths["residuals"])
    except ResidualFileError as exc:
        raise QfitError(f"{exc}; run 'qfit {project_path}' again") from None
    if tuple(part.name for part in result.experiments) != names:
        raise QfitError(f"{summary_path}: the results are of the experiments "
                        f"{', '.join(p.name for p in result.experiments) or '(none)'}, the "
                        f"project has {', '.join(names) or 'none'}; run 'qfit {project_path}' "
                        f"again")
    if names:
        result = replace(result, experiments=tuple(
            replace(part, trajectory=read_trajectory(paths[f"plot:{part.name}"]),
                    residuals=_experiment_residuals(residuals, part.name))
            for part in result.experiments))
    else:
        result = replace(result, trajectory=read_trajectory(paths["plot"]), residuals=residuals)
    views = _views(result, stem, project_path)
    for own, _, _ in views:
        _check_windows(args.window, own.trajectory)
    written = []
    for own, own_stem, project in views:
        written += write_figures(own, folder, own_stem, windows=args.window,
                                 fmt=args.plot_format or "png",
                                 eig=_eig(folder, own_stem, summary_path), dpi=args.dpi,
                                 controls=read_controls(project))
    written += _profile_figure(folder, stem, summary_path, args.plot_format or "png", args.dpi)
    return 0, "wrote " + ", ".join(str(p) for p in written)


def _experiment_names(project_path: Path) -> tuple[str, ...]:
    """The experiments of a joint project (none for one project, or one
    that cannot be read: the result files say what there is)."""
    from qfit import api

    try:
        return api.experiment_names(api.load_project(project_path, check_files=False))
    except QfitError:
        return ()


def _profile_figure(folder: Path, stem: str, results: Path, fmt: str, dpi: int) -> list[Path]:
    """The figure of ``qfit profile`` if its file is newer than the fit ``results``."""
    path = folder / f"{stem}.profile.yaml"
    if not path.is_file():
        return []
    if path.stat().st_mtime_ns < results.stat().st_mtime_ns:
        log.warning(f"{path} is older than the fit results {results.name}; profiles not "
                    f"plotted (run 'qfit profile' again)")
        return []
    from qfit.plot_profile import read_profile, write_profile_figure

    figure = folder / f"{stem}.profile.{fmt}"
    return [write_profile_figure(figure, read_profile(path), f"{stem}.qfp", dpi, fmt)]
