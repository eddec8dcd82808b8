"""``qfit multistart project.qfp -n N [--seed S]``: local fits from N starts.

Start 0 is the project's start, the others a Latin hypercube over the bounds
of the free unknowns (log-scaled where a positive range spans more than a
decade); every start is a full fit, run by ``-j N`` local worker processes
or on a Dask cluster (``--scheduler``).  The distinct optima, their
frequencies and the failed starts are printed (the maths:
:mod:`qfit.analysis.multistart`).  The best optimum's fit is written as the
ordinary result files (PROJECT.m, .yaml, .plot, ...) with a ``multistart``
section; ``PROJECT.multistart.yaml`` holds every start and
``PROJECT.multistart.png`` the waterfall plot.  Nothing depends on the
number of workers or the order in which their fits finish.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from pathlib import Path

from qfit.commands import options
from qfit.errors import EXIT_FAILURE, OptionError, QfitError

HELP = ("fit from N starts (the project's and a Latin hypercube within the bounds): the "
        "distinct optima and their frequencies; writes the best as the results, "
        "PROJECT.multistart.yaml and the waterfall PROJECT.multistart.png")

EPILOG = options.epilog("""\
exit status: 0 success, 2 bad input (project, data, model or option), 3 no
start converged (the best finished fit is written, marked unconverged), 1 any
other failure (every start failed).
""")

FORMAT = "qfit-multistart-1"
DEFAULT_STARTS = 20
#: optima whose values are printed side by side
SHOWN_OPTIMA = 5


class AllStartsFailed(QfitError):
    exit_status = EXIT_FAILURE


def parents() -> list:
    return [options.project(), options.force(),
            options.output_dir("folder for the result files (default: beside the project file)"),
            options.integrator_tol(), options.integrator_choice()]


def add_arguments(parser) -> None:
    parser.add_argument("-n", "--starts", type=int, default=DEFAULT_STARTS, metavar="N",
                        help=f"number of starts, the project's own included "
                        f"(default {DEFAULT_STARTS})")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="seed of the Latin hypercube (default 0)")
    parser.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                        help="local worker processes (default: one per core; 1: in this process)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run the fits on this Dask distributed scheduler "
                        "(tcp://host:port; needs qfit[dask])")
    parser.add_argument("-a", "--kkt-tol", type=float, default=1e-6, metavar="TOL",
                        help="convergence tolerance of each fit, as for 'qfit fit' (default 1e-6)")
    parser.add_argument("-i", "--max-iter", type=int, default=100, metavar="N",
                        help="maximum number of Gauss-Newton iterations per fit (default 100)")
    parser.add_argument("--start", choices=("simulation", "data"), default="data",
                        help="where each fit's shooting nodes start, as for 'qfit fit' "
                        "(default data)")


def check_options(args) -> None:
    if args.starts < 1:
        raise OptionError(f"-n (number of starts) must be >= 1, got {args.starts}")
    if args.seed < 0:
        raise OptionError(f"--seed must be >= 0, got {args.seed}")
    if not args.kkt_tol > 0:
        raise OptionError(f"-a (KKT tolerance) must be > 0, got {args.kkt_tol:g}")
    if args.max_iter < 0:
        raise OptionError(f"-i (maximum iterations) must be >= 0, got {args.max_iter}")
    options.check_integrator_tol(args.tol)


class StartsProgress:
    """The live line while the starts run: done/total, best objective, elapsed, remaining."""

    def __init__(self, progress, total: int):
        self.progress, self.total, self.done = progress, total, 0
        self.best = math.inf
        self.started = time.monotonic()
        progress.begin(f"multistart: 0/{total} starts done")

    def __call__(self, index: int, outcome) -> None:
        self.done += 1
        if outcome.converged and outcome.objective < self.best:
            self.best = outcome.objective
        elapsed = time.monotonic() - self.started
        left = elapsed / self.done * (self.total - self.done)
        best = f", best objective {self.best:.6e}" if math.isfinite(self.best) else ""
        self.progress.begin(f"multistart: {self.done}/{self.total} starts done{best}, "
                            f"{elapsed:.0f} s elapsed, about {left:.0f} s left")


def run(args, progress):
    from qfit import api
    from qfit.commands.fit import check_output_dir, format_estimates
    from qfit.io.yamlfile import write_yaml
    from qfit.parallel import ProblemShipment, executor
    from qfit.plot_multistart import write_waterfall

    check_options(args)
    progress.begin("reading the project")
    project_path = Path(args.project)
    project = api.load_project(project_path)
    paths = api.result_paths(project_path, args.output_dir, api.experiment_names(project))
    check_output_dir(paths["m"].parent)
    problem = api.load_problem(project, force=args.force, progress=progress)
    fit_options = api.FitOptions(kkt_tol=args.kkt_tol, max_iter=args.max_iter, rtol=args.tol,
                                 start=args.start, integrator=args.integrator)
    on_result = StartsProgress(progress, args.starts)
    shipment = ProblemShipment.from_project(project_path)
    with executor(args.jobs, args.scheduler) as pool:
        found = api.multistart(problem, shipment, fit_options, args.starts, args.seed,
                               pool=pool, on_result=on_result)
    best = found.best_start
    if best is None:
        first = found.outcomes[0]
        raise AllStartsFailed(f"all {len(found.outcomes)} starts failed; start 0: "
                              f"{first.message}")
    progress.begin(f"fitting the best start ({best}) again for the result files")
    values = found.design.start_values(best) if best else {}
    result = api.fit(problem, fit_options, start=api.StartPoint(values=values))
    result = replace(result, multistart=found.section())
    progress.begin("writing the result files")
    written = api.write_results(result, problem, paths)
    data = found.file_data(result.project, result.model)
    stem = project_path.stem
    folder = paths["m"].parent
    header = (f"qfit {result.version} multistart: project {result.project}, model "
              f"{result.model}")
    written.append(write_yaml(folder / f"{stem}.multistart.yaml", header,
                              {"format": FORMAT, **data}))
    progress.begin("drawing the waterfall")
    written.append(write_waterfall(data, folder / f"{stem}.multistart.png"))
    progress.end()
    text = None
    if not args.quiet:
        text = "\n".join([format_multistart(found), "", result.message,
                          f"objective {result.objective:.6e}", "",
                          format_estimates(result), "",
                          f"wrote {', '.join(str(p) for p in written)}"])
    return result.exit_status, text


def format_multistart(found) -> str:
    """The optima and the starts that failed or did not converge."""
    counts = (f"{found.count('converged')} converged, {found.count('not_converged')} not "
              f"converged, {found.count('failed')} failed")
    lines = [f"multistart: {len(found.outcomes)} starts (seed {found.design.seed}): {counts}; "
             f"{len(found.optima)} distinct optima; best: start {found.best_start}"]
    if found.optima:
        lines += ["", f"{'optimum':>7s}  {'objective':>14s}  {'frequency':>9s}  starts"]
        for o in found.optima:
            lines.append(f"{o.number:7d}  {o.objective:14.7e}  {o.frequency:9d}  "
                         f"{_indices(o.starts)}")
        lines += ["", _values_table(found)]
    for o in found.outcomes:
        if not o.converged:
            what = "failed" if o.status == "failed" else f"not converged ({o.status})"
            lines.append(f"start {o.index} {what}: {o.message}")
    return "\n".join(lines)


def _indices(starts, limit: int = 12) -> str:
    shown = ", ".join(str(i) for i in starts[:limit])
    return shown + (f", ... ({len(starts) - limit} more)" if len(starts) > limit else "")


def _values_table(found) -> str:
    optima = found.optima[:SHOWN_OPTIMA]
    labels = found.design.labels
    width = max(len(label) for label in labels)
    lines = [f"{'value':{width}s}  " + "  ".join(f"{'optimum ' + str(o.number):>14s}"
                                                 for o in optima)]
    for i, label in enumerate(labels):
        lines.append(f"{label:{width}s}  " + "  ".join(f"{o.values[i]:14.7g}" for o in optima))
    return "\n".join(lines)
