"""``qfit [options] project.qfp``: fit, write project.m / project.plot / restart."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from qfit.commands import options
from qfit.errors import OptionError
from qfit.io.paths import result_paths


#: the values of --start (qfit.api.START_CHOICES; the numerics are not imported here)
START_CHOICES = ("simulation", "data")

HELP = "fit the project (the default command: 'qfit project.qfp')"

EPILOG = options.epilog("""\
exit status: 0 converged, 3 not converged (results are still written, marked
not converged), 4 converged with warnings and --strict was given, 2 bad input
(project, data, model or option), 1 any other failure.
""")


def parents() -> list:
    return [options.project(), options.force(),
            options.output_dir("folder for the result files (default: beside the project file)"),
            options.integrator_tol(), options.integrator_choice()]


def add_arguments(fit) -> None:
    fit.add_argument("-R", "--residuals", action="store_true",
                     help="print the l1 and l2 residual norms per output")
    fit.add_argument("-a", "--kkt-tol", type=float, default=1e-6, metavar="TOL",
                     help="convergence tolerance: converged when the next Gauss-Newton step "
                     "would move the estimate by less than sqrt(2 TOL) standard deviations "
                     "and the matching conditions hold to the integrator tolerance "
                     "(default 1e-6)")
    fit.add_argument("-c", "-w", "--continue", dest="continue_", action="store_true",
                     help="warm start from the previous solution (the restart file beside "
                     "the results)")
    fit.add_argument("-i", "--max-iter", type=int, default=100, metavar="N",
                     help="maximum number of Gauss-Newton iterations (default 100)")
    fit.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                     help="end the fit after SECONDS of wall time (counted from the start of "
                     "the command; checked between iterations and between the trial points of a "
                     "line search), as after the iteration limit: exit 3, the results of "
                     "the last iterate written, marked not converged (default: no limit)")
    fit.add_argument("--strict", action="store_true",
                     help="exit with status 4 when the fit converged but with warnings "
                     "(for make and CI)")
    fit.add_argument("--start", choices=START_CHOICES, default="data",
                     help="where the shooting nodes start: 'data' (states that an output "
                     "observes from its smoothed measurements, the others from a forward "
                     "simulation; the default) or 'simulation' (all from a forward simulation "
                     "with the initial guesses); a warm start (-c) takes the restart file's "
                     "nodes")
    fit.add_argument("--gnuplot", action="store_true",
                     help="also write PROJECT.gp, a gnuplot script that draws PROJECT.plot "
                     "('gnuplot -p PROJECT.gp')")
    fit.add_argument("-l", "--levenberg", type=float, default=0.0, metavar="LAMBDA",
                     help="Levenberg-Marquardt regularisation factor (default 0)")
    from qfit.commands.plot import add_plot_options

    add_plot_options(fit, for_fit=True)


def check_options(args) -> None:
    if not args.kkt_tol > 0:
        raise OptionError(f"-a (KKT tolerance) must be > 0, got {args.kkt_tol:g}")
    if args.max_iter < 0:
        raise OptionError(f"-i (maximum iterations) must be >= 0, got {args.max_iter}")
    if not (args.levenberg >= 0 and math.isfinite(args.levenberg)):
        raise OptionError(f"-l (Levenberg-Marquardt factor) must be >= 0, got {args.levenberg:g}")
    limit = args.time_limit
    if limit is not None and not (limit > 0 and math.isfinite(limit)):
        raise OptionError(f"--time-limit must be a number of seconds > 0, got {limit:g}")
    options.check_integrator_tol(args.tol)


def check_output_dir(folder: Path) -> None:
    """Fail before the work, not after it, if results cannot go to ``folder``."""
    if folder.exists() and not folder.is_dir():
        raise OptionError(f"-o {folder}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OptionError(f"-o {folder}: cannot create the folder ({exc.strerror})") from None


def iteration_line(info, verbose: bool = False) -> str:
    line = (f"{info.iteration:4d}  {info.objective:13.6e}  {info.infeasibility:10.3e}  "
            f"{info.step_norm:10.3e}  {info.step_length:7.4f}  {info.n_active:6d}")
    if verbose:
        line += f"  {info.kkt:10.3e}  {info.merit_weight:10.3e}  {info.failed_trials:6d}"
    return line


ITERATION_HEADER = " it     objective      infeas.   step norm    alpha  active"
VERBOSE_HEADER = "     measure  merit wt.  failed"


def format_estimates(result) -> str:
    rows = [e for e in result.unknowns if not e.fixed]
    if not rows:
        return "no free unknowns"
    width = max(len(e.label) for e in rows)
    lines = [f"{'unknown':{width}s}  {'value':>14s}  {'std dev':>11s}  {'rel':>8s}  "
             f"{'95% interval':>29s}  unit"]
    for e in rows:
        if e.at_bound:
            note = "at lower bound" if e.value <= e.lower else "at upper bound"
            lines.append(f"{e.label:{width}s}  {e.value:14.7g}  {'':>11s}  {'':>8s}  "
                         f"{note:>29s}  {e.unit}")
            continue
        if not e.identifiable:
            lines.append(f"{e.label:{width}s}  {e.value:14.7g}  {'':>11s}  {'':>8s}  "
                         f"{'not identifiable':>29s}  {e.unit}")
            continue
        rel = f"{e.rel_std_percent:7.2f}%" if math.isfinite(e.rel_std_percent) else "    inf"
        lines.append(f"{e.label:{width}s}  {e.value:14.7g}  {e.std:11.4g}  {rel:>8s}  "
                     f"[{e.ci_lower:13.6g}, {e.ci_upper:13.6g}]  {e.unit}")
    return "\n".join(lines)


def format_integrator(report: dict) -> str:
    """The -v line on the stepper: its name and the accepted steps per method of
    the last linearization."""
    steps = report.get("steps") or {}
    total = sum(steps.values())
    per_method = ", ".join(f"{name} {count}" for name, count in steps.items())
    return (f"integrator {report['method']}: {total} accepted steps in the last "
            f"linearization ({per_method})")


def format_norms(result) -> str:
    from qfit.fit.result import OutputNorms

    width = max((len(o.name) for o in result.outputs), default=6)
    lines = [f"{'output':{width}s}  used  {'n':>7s}  {'weighted l1':>12s}  {'l2':>11s}  "
             f"{'l2/sample':>10s}  {'unweighted l1':>13s}  {'l2':>11s}  {'l2/sample':>10s}"]
    for o in result.outputs:
        lines.append(
            f"{o.name:{width}s}  {'yes' if o.used else 'no ':4s}  {o.n:7d}  {o.weighted_l1:12.5g}  "
            f"{o.weighted_l2:11.5g}  {OutputNorms.per_sample(o.weighted_l2, o.n, True):10.4g}  "
            f"{o.unweighted_l1:13.5g}  {o.unweighted_l2:11.5g}  "
            f"{OutputNorms.per_sample(o.unweighted_l2, o.n, True):10.4g}")
    return "\n".join(lines)


def run(args, progress) -> int:
    from qfit import api
    from qfit.commands.plot import plot_after_fit, wants_plot
    from qfit.io.restart import read_restart

    started = time.monotonic()
    check_options(args)
    progress.begin("reading the project")
    project_path = Path(args.project)
    project = api.load_project(project_path)
    paths = result_paths(project_path, args.output_dir, api.experiment_names(project))
    check_output_dir(paths["m"].parent)
    problem = api.load_problem(project, force=args.force, progress=progress)
    restart = read_restart(paths["restart"]) if args.continue_ else None
    fit_options = api.FitOptions(kkt_tol=args.kkt_tol, max_iter=args.max_iter,
                                 levenberg=args.levenberg, rtol=args.tol,
                                 start=args.start, time_limit=args.time_limit, started=started,
                                 integrator=args.integrator)
    out = sys.stdout

    def on_iteration(info):
        progress.end()  # its live line goes before the iteration's line
        if info.iteration == 0:
            out.write(ITERATION_HEADER + (VERBOSE_HEADER if args.verbose else "") + "\n")
        out.write(iteration_line(info, args.verbose) + "\n")
        out.flush()

    result = api.fit(problem, fit_options, restart=restart,
                     on_iteration=None if args.quiet else on_iteration,
                     on_phase=progress.begin)
    progress.begin("writing the result files")
    written = api.write_results(result, problem, paths)
    if args.gnuplot:
        from qfit.io.gnuplot import write_gnuplot

        title = f"project {result.project}, model {result.model}, {result.status}"
        if result.experiments:
            for part in result.experiments:
                written.append(write_gnuplot(part.trajectory, paths[f"plot:{part.name}"],
                                             f"{title}, experiment {part.name}"))
        else:
            written.append(write_gnuplot(result.trajectory, paths["plot"], title))
    figures = []
    if wants_plot(args):
        progress.begin("drawing the figures")
        figures = plot_after_fit(args, result, paths)
    progress.end()
    if not args.quiet:
        out.write(f"\n{result.message}\n")
        vf = ("undefined" if result.variance_factor is None
              else f"{result.variance_factor:.4g}")
        q = "undefined" if result.goodness_of_fit is None else f"{result.goodness_of_fit:.3g}"
        out.write(f"objective {result.objective:.6e} (continuous trajectory "
                  f"{result.objective_continuous:.6e}), chi2 {result.chi2:.6e}, "
                  f"{result.n_residuals} residuals, {result.dof} degrees of freedom, "
                  f"variance factor {vf}, Q {q}\n\n")
        out.write(format_estimates(result) + "\n")
        if args.verbose and result.integrator is not None:
            out.write("\n" + format_integrator(result.integrator) + "\n")
    if args.residuals:
        out.write("\n" + format_norms(result) + "\n")
    if not args.quiet:
        out.write(f"\nwrote {', '.join(str(p) for p in written + figures)}\n")
    failing = args.strict and result.exit_status_for(True) != result.exit_status
    if not args.quiet or failing:   # -q prints errors only, and then they are errors
        for text in result.warnings:
            sys.stderr.write(f"qfit: warning: {text}\n")
    if not result.converged:
        sys.stderr.write(f"qfit: {result.message}\n")
    return result.exit_status_for(args.strict)
