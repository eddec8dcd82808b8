"""``qfit profile project.qfp``: profile likelihoods of the free unknowns.

For each chosen unknown (``--unknowns a,b``; default every free unknown)
the profile steps it away from the fit's optimum on both sides and refits
the others with it pinned (:mod:`qfit.analysis.profile` has the
mathematics), up to the threshold of ``--level``, the bound or ``--points``
points per side.  The sides are independent tasks: ``-j N`` runs them in N
local worker processes (default: one per core; ``-j 1`` in this process),
``--scheduler ADDRESS`` on a Dask cluster (:mod:`qfit.parallel`).

The optimum is the last fit's when its results (``PROJECT.yaml`` and
``PROJECT.restart.json``, in ``-o DIR`` or beside the project) are newer
than every input of ``qfit deps`` and were made with the same integrator
tolerance; otherwise the project is fitted first and those results are
written, so that the profile always belongs to the results beside it.

Writes ``PROJECT.profile.yaml`` (for each unknown its points, both
intervals, how each side ended and the verdicts) and ``PROJECT.profile.png``
(one panel per unknown, :mod:`qfit.plot_profile`).
"""

from __future__ import annotations

import math
from pathlib import Path

from qfit.commands import options
from qfit.errors import OptionError

HELP = ("profile likelihoods: step each free unknown away from the optimum and refit the "
        "others; intervals beside the linearised ones, non-identifiable unknowns flagged; "
        "writes PROJECT.profile.yaml and PROJECT.profile.png")

#: iterations of a warm-started fit at one point of a profile
DEFAULT_POINT_ITERATIONS = 30
DEFAULT_POINTS = 20


def parents() -> list:
    return [options.project(), options.force(),
            options.output_dir("folder of the fit's results, where PROJECT.profile.yaml and "
                               "PROJECT.profile.png go too (default: beside the project)"),
            options.integrator_tol()]


def add_arguments(parser) -> None:
    parser.add_argument("--unknowns", metavar="A,B", default=None,
                        help="the unknowns to profile, by label (x_v(0) for an initial "
                        "state, delay(z) for a delay; default: every free unknown)")
    parser.add_argument("--points", type=int, default=DEFAULT_POINTS, metavar="N",
                        help=f"at most N points on each side of the optimum (default "
                        f"{DEFAULT_POINTS})")
    parser.add_argument("--level", type=float, default=0.95, metavar="P",
                        help="confidence level of the threshold and of both intervals "
                        "(default 0.95)")
    parser.add_argument("-a", "--kkt-tol", type=float, default=1e-6, metavar="TOL",
                        help="convergence tolerance of the fits at the points (default 1e-6)")
    parser.add_argument("-i", "--max-iter", type=int, default=DEFAULT_POINT_ITERATIONS,
                        metavar="N", help="iterations of the fit at each point (default "
                        f"{DEFAULT_POINT_ITERATIONS}: warm-started fits need few)")
    parser.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                        help="end a side of a profile after SECONDS (default: no limit); "
                        "its unknown then counts as practically non-identifiable")
    parser.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                        help="N local worker processes (default: one per core; 1: in this "
                        "process)")
    parser.add_argument("--scheduler", metavar="ADDRESS", default=None,
                        help="run the profile fits on the Dask cluster at ADDRESS "
                        "(tcp://host:port; needs pip install 'qfit[dask]')")


def check_options(args) -> None:
    if args.points < 2:
        raise OptionError(f"--points must be >= 2, got {args.points}")
    if not 0.0 < args.level < 1.0:
        raise OptionError(f"--level must lie strictly between 0 and 1, got {args.level:g}")
    if not (args.kkt_tol > 0 and math.isfinite(args.kkt_tol)):
        raise OptionError(f"-a (KKT tolerance) must be > 0, got {args.kkt_tol:g}")
    if args.max_iter < 1:
        raise OptionError(f"-i (iterations per point) must be >= 1, got {args.max_iter}")
    if args.time_limit is not None and not (args.time_limit > 0
                                            and math.isfinite(args.time_limit)):
        raise OptionError(f"--time-limit must be a number of seconds > 0, got "
                          f"{args.time_limit:g}")
    options.check_integrator_tol(args.tol)


def chosen_unknowns(text: str | None, labels) -> list[str]:
    """The labels of ``--unknowns`` (default all), each checked against ``labels``."""
    if text is None:
        return list(labels)
    import difflib

    chosen = [word.strip() for word in text.split(",") if word.strip()]
    if not chosen:
        raise OptionError("--unknowns names no unknown")
    for word in chosen:
        if word not in labels:
            close = difflib.get_close_matches(word, labels, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise OptionError(f"--unknowns: no free unknown '{word}'{hint}; the free unknowns "
                              f"are {', '.join(labels)}")
    return list(dict.fromkeys(chosen))


def up_to_date_fit(project, paths, tol: float):
    """The last fit's FitResult with its nodes and q, or None when its results
    are missing, older than an input, or made with another tolerance."""
    from qfit.commands.deps import inputs
    from qfit.errors import QfitError
    from qfit.io.restart import read_restart
    from qfit.io.summary import read_summary, result_from_summary

    if not all(paths[kind].is_file() for kind in ("yaml", "restart")):
        return None
    oldest = min(paths[kind].stat().st_mtime_ns for kind in ("yaml", "restart"))
    if any(p.is_file() and p.stat().st_mtime_ns > oldest for p in inputs(project)):
        return None
    try:
        summary = read_summary(paths["yaml"])
        if summary.get("options", {}).get("integrator_tol") != tol:
            return None
        result = result_from_summary(summary, None, paths["yaml"])
        return result, read_restart(paths["restart"])
    except QfitError:
        return None


def optimum_result(args, project, problem, paths, progress):
    """(FitResult, its restart file or None, what was written): the
    up-to-date fit, or a new one."""
    from qfit import api

    found = up_to_date_fit(project, paths, args.tol)
    if found is not None:
        result, restart = found
        return result, restart, []
    progress.begin("fitting the project first (no up-to-date results)")
    result = api.fit(problem, api.FitOptions(kkt_tol=args.kkt_tol, rtol=args.tol),
                     on_phase=progress.begin)
    return result, None, api.write_results(result, problem, paths)


def run(args, progress) -> tuple[int, str]:
    from qfit import api
    from qfit.commands.fit import check_output_dir
    from qfit.io.yamlfile import write_yaml
    from qfit.parallel import ProblemShipment, executor

    check_options(args)
    project_path = Path(args.project)
    progress.begin("reading the project")
    project = api.load_project(project_path)
    paths = api.result_paths(project_path, args.output_dir, api.experiment_names(project))
    check_output_dir(paths["m"].parent)
    problem = api.load_problem(project, force=args.force, progress=progress)
    labels = chosen_unknowns(args.unknowns, problem.labels)
    result, restart, written = optimum_result(args, project, problem, paths, progress)
    optimum = api.profile_optimum(result, problem, args.level, restart)
    with executor(args.jobs, args.scheduler) as pool:
        source = (api.loaded_problem(problem) if pool.workers == 1 and args.scheduler is None
                  else ProblemShipment.from_project(project_path))
        tasks = api.profile_tasks(source, optimum, labels, points=args.points,
                                  kkt_tol=args.kkt_tol, rtol=args.tol,
                                  max_iter=args.max_iter, time_limit=args.time_limit)
        done = []

        def on_result(index, outcome):
            done.append(index)
            progress.begin(f"profiles: {len(done)} of {len(tasks)} sides done")

        progress.begin(f"profiles: 0 of {len(tasks)} sides done")
        sides = pool.map(api.profile_side, tasks, on_result)
    profiles = api.profiles(optimum, labels, sides)
    folder, stem = paths["m"].parent, paths["m"].stem
    header = (f"qfit {result.version} profiles: project {project_path.name}, model "
              f"{project.model}, level {args.level:g}")
    document = api.profile_document(optimum, profiles)
    written.append(write_yaml(folder / f"{stem}.profile.yaml", header, document))
    progress.begin("drawing the profiles")
    from qfit.plot_profile import write_profile_figure

    written.append(write_profile_figure(folder / f"{stem}.profile.png", document,
                                        project_path.name))
    progress.end()
    notes = [note for p in profiles for note in p.notes]
    blocks = [format_profiles(optimum, profiles), "\n".join(notes),
              f"wrote {', '.join(str(p) for p in written)}"]
    return 0, "\n\n".join(block for block in blocks if block)


def format_profiles(optimum, profiles) -> str:
    """The table: value, linearised and profile interval of each unknown."""
    width = max([len("unknown")] + [len(p.label) for p in profiles])
    level = f"{100 * optimum.level:g}%"
    lines = [f"{'unknown':{width}s}  {'value':>13s}  {level + ' linearised':>29s}  "
             f"{level + ' profile':>29s}  verdict"]
    for p in profiles:
        verdict = ("structurally non-identifiable" if p.structurally_non_identifiable
                   else "practically non-identifiable" if p.practically_non_identifiable
                   else "")
        lines.append(f"{p.label:{width}s}  {p.value:13.6g}  {_interval(p.linear_interval)}  "
                     f"{_interval(p.profile_interval)}  {verdict}".rstrip())
    return "\n".join(lines)


def _interval(pair) -> str:
    lo, hi = pair
    return f"[{lo:13.6g}, {hi:13.6g}]"
