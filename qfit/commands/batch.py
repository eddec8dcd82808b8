"""``qfit batch *.qfp [-j N | --scheduler ADDRESS]``: fit many projects.

Each project is fitted as ``qfit PROJECT`` fits it (the same options, the
same result files), unless its results are up to date by the rules of
``qfit deps``: every result file exists and none is older than the
project, data and model files.  The fits run in parallel
(:mod:`qfit.parallel`); every worker gets the project's files with its task
(a :class:`~qfit.parallel.ProblemShipment`), on this machine as on a
cluster.  Each result set is written in this process as its fit arrives, so
an interrupted run keeps the fits that finished and a rerun skips them.
A project that cannot be read or fitted is reported and the others go on.

Exit status: the worst of the projects', as the fit exits with them, in
the order 1 (another failure) > 2 (bad input) > 3 (not converged) > 4
(warnings, --strict) > 0.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from qfit.commands import options
from qfit.errors import (EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_NOT_CONVERGED, EXIT_OK,
                         EXIT_WARNINGS, OptionError, QfitError)

HELP = ("fit many projects in parallel, each as 'qfit PROJECT' would, skipping those whose "
        "results are up to date")

EPILOG = options.epilog("""\
exit status: the worst of the projects' statuses, as the fit exits with them:
1 (any other failure) before 2 (bad input: project, data, model or option)
before 3 (not converged) before 4 (warnings, with --strict) before 0 (every
project fitted and converged, or up to date).
""")

#: exit statuses from the best to the worst
SEVERITY = (EXIT_OK, EXIT_WARNINGS, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT, EXIT_FAILURE)


def parents() -> list:
    return [options.output_dir("folder for the result files of every project (default: beside "
                               "each project file)"),
            options.integrator_tol(), options.integrator_choice(), options.parallel()]


def add_arguments(parser) -> None:
    parser.add_argument("projects", nargs="+", metavar="project", help="the project files (.qfp)")
    parser.add_argument("-a", "--kkt-tol", type=float, default=1e-6, metavar="TOL",
                        help="convergence tolerance, as for the fit (default 1e-6)")
    parser.add_argument("-i", "--max-iter", type=int, default=100, metavar="N",
                        help="maximum number of Gauss-Newton iterations (default 100)")
    parser.add_argument("-l", "--levenberg", type=float, default=0.0, metavar="LAMBDA",
                        help="Levenberg-Marquardt regularisation factor (default 0)")
    parser.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                        help="end each fit after SECONDS of wall time, as the fit does "
                        "(default: no limit)")
    parser.add_argument("--start", choices=("simulation", "data"), default="data",
                        help="where the shooting nodes start, as for the fit (default data)")
    parser.add_argument("--strict", action="store_true",
                        help="a fit that converged with warnings counts as exit status 4")


@dataclass(frozen=True)
class FitTask:
    """What a worker fits: a shipped project with the fit's options."""

    shipment: object          # qfit.parallel.ProblemShipment
    options: object           # qfit.api.FitOptions


@dataclass(frozen=True)
class FitOutcome:
    """A worker's answer: the result and the unknowns' labels, or what failed."""

    result: object = None
    labels: tuple = ()
    status: int = EXIT_OK
    message: str = ""


def fit_shipped(task: FitTask) -> FitOutcome:
    """On the worker: build the shipped problem and fit it."""
    from qfit import api
    from qfit.parallel.executors import failure_message

    try:
        problem = task.shipment.problem()
        result = api.fit(problem, task.options)
    except QfitError as exc:
        return FitOutcome(status=exc.exit_status, message=failure_message(exc))
    return FitOutcome(result, tuple(problem.labels))


def up_to_date(project_path: Path, output_dir: str | None) -> bool:
    """The rules of ``qfit deps``: no result file missing or older than an input."""
    from qfit import api
    from qfit.commands.deps import inputs, targets

    project = api.load_project(project_path, check_files=False)
    try:
        oldest = min(p.stat().st_mtime_ns for p in targets(project_path, output_dir))
        newest = max(p.stat().st_mtime_ns for p in inputs(project))
    except OSError:   # a result file missing, or an input (the fit says which)
        return False
    return oldest >= newest


def distinct_projects(names: list[str], output_dir: str | None) -> list[Path]:
    """The projects, each once; fails if two would write the same result files."""
    from qfit.io.paths import result_paths

    seen, projects, writers = set(), [], {}
    for name in names:
        key = os.path.realpath(name)
        if key in seen:
            continue
        seen.add(key)
        path = Path(name)
        results = os.path.realpath(result_paths(path, output_dir)["m"])
        if results in writers:
            raise OptionError(f"{writers[results]} and {path} would write the same result "
                              f"files ({Path(results).name} in one folder); rename one or "
                              f"fit them in separate runs")
        writers[results] = path
        projects.append(path)
    return projects


class Batch:
    """The projects of one run, what became of each, and its summary."""

    def __init__(self, projects: list[Path], args):
        self.projects, self.args = projects, args
        self.lines: dict[int, str] = {}
        self.statuses: dict[int, int] = {}

    def settle(self, index: int, status: int, what: str) -> None:
        self.statuses[index] = status
        self.lines[index] = f"{self.projects[index]}: {what}"
        if self.args.quiet and status != EXIT_OK:   # -q prints the failures only
            sys.stderr.write(f"qfit: {self.lines[index]}\n")

    def fail(self, index: int, status: int, message: str) -> None:
        self.settle(index, status, f"failed: {message}")

    def write(self, index: int, outcome) -> None:
        """Write a fit's result set (in this process, as it arrives)."""
        from qfit.io.paths import result_paths
        from qfit.io.resultset import write_result_set
        from qfit.parallel import TaskFailure

        if isinstance(outcome, TaskFailure):
            return self.fail(index, EXIT_FAILURE, outcome.message)
        if outcome.result is None:
            return self.fail(index, outcome.status, outcome.message)
        result = outcome.result
        try:
            write_result_set(result, outcome.labels,
                             result_paths(self.projects[index], self.args.output_dir))
        except OSError as exc:
            return self.fail(index, EXIT_FAILURE, f"cannot write the results "
                             f"({exc.filename}: {exc.strerror or exc})")
        state = "converged" if result.converged else f"not converged ({result.message})"
        warned = f", {len(result.warnings)} warning(s) in the .yaml" if result.warnings else ""
        self.settle(index, result.exit_status_for(self.args.strict),
                    f"fitted, {state}, objective {result.objective:.6e}{warned}")

    def summary(self) -> str:
        lines = [self.lines[i] for i in sorted(self.lines)]
        counts = {what: sum(1 for line in self.lines.values() if f": {what}" in line)
                  for what in ("fitted", "up to date", "failed")}
        left = len(self.projects) - len(self.lines)
        tail = f", {left} not run" if left else ""
        lines.append(f"{len(self.projects)} projects: {counts['fitted']} fitted, "
                     f"{counts['up to date']} up to date, {counts['failed']} failed{tail}")
        return "\n".join(lines)

    def status(self) -> int:
        return max(self.statuses.values(), key=SEVERITY.index, default=EXIT_OK)


def run(args, progress):
    from qfit import api
    from qfit.commands.fit import check_options, check_output_dir
    from qfit.parallel import ProblemShipment, executor
    from qfit.parallel.progress import TaskProgress

    check_options(args)
    projects = distinct_projects(args.projects, args.output_dir)
    if args.output_dir:
        check_output_dir(Path(args.output_dir))
    fit_options = api.FitOptions(kkt_tol=args.kkt_tol, max_iter=args.max_iter,
                                 levenberg=args.levenberg, rtol=args.tol, start=args.start,
                                 time_limit=args.time_limit, integrator=args.integrator)
    batch = Batch(projects, args)
    todo, tasks = [], []
    progress.begin("reading the projects")
    for index, path in enumerate(projects):
        try:
            if up_to_date(path, args.output_dir):
                batch.settle(index, EXIT_OK, "up to date")
                continue
            tasks.append(FitTask(ProblemShipment.from_project(path), fit_options))
            todo.append(index)
        except QfitError as exc:
            batch.fail(index, exc.exit_status, str(exc).splitlines()[0])
    progress.end()
    if tasks:
        _fit_all(batch, todo, tasks, args, progress, executor, TaskProgress)
    return batch.status(), batch.summary()


def _fit_all(batch: Batch, todo: list[int], tasks: list, args, progress, executor,
             task_progress) -> None:
    jobs = args.jobs
    if args.scheduler is None:
        jobs = min(jobs or os.cpu_count() or 1, len(tasks))
    with executor(jobs, args.scheduler) as pool, \
            task_progress(progress, len(tasks), "fits") as bar:
        def on_result(i, outcome):
            batch.write(todo[i], outcome)
            result = getattr(outcome, "result", None)
            bar.task_done(None if result is None else result.objective)

        try:
            pool.map(fit_shipped, tasks, on_result)
        except KeyboardInterrupt:
            bar.close()
            if not args.quiet:   # what finished is written: say so before the CLI's line
                sys.stdout.write(batch.summary() + "\n")
                sys.stdout.flush()
            raise
