"""``qfit simulate project.qfp``: forward simulation, .plot, synthetic data."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from qfit.commands import options
from qfit.errors import OptionError


#: the seeds of a joint project's experiments lie this far apart
EXPERIMENT_SEEDS = 1_000_003

HELP = ("integrate with the initial values, write PROJECT.sim.plot and optionally synthetic "
        "measurements")


def parents() -> list:
    return [options.project(), options.force(),
            options.output_dir("folder for PROJECT.sim.plot (default: beside the project)"),
            options.integrator_tol(), options.integrator_choice()]


def add_arguments(simulate) -> None:
    simulate.add_argument("--write-measurements", metavar="DIR", type=options.folder_name,
                          help="write synthetic measurement files into DIR, each named as "
                          "the last part of its file in the outputs block (a joint "
                          "project: each experiment's into DIR/EXPERIMENT, with its own "
                          "noise)")
    simulate.add_argument("--format", choices=("text", "csv"), default="text",
                          help="measurement files: text (one value per line, the default) or "
                          "csv (tables with a time column t)")
    simulate.add_argument("--noise", type=float, default=0.0, metavar="REL",
                          help="Gaussian noise, standard deviation REL times the signal's "
                          "peak-to-peak range (default 0)")
    simulate.add_argument("--seed", type=int, default=0, help="random seed for the noise")
    simulate.add_argument("--gnuplot", action="store_true",
                          help="also write PROJECT.sim.gp, a gnuplot script that draws "
                          "PROJECT.sim.plot ('gnuplot -p PROJECT.sim.gp')")


def run(args, progress_factory) -> tuple[int, str]:
    from qfit import api

    if not (args.noise >= 0 and math.isfinite(args.noise)):
        raise OptionError(f"--noise must be a finite number >= 0, got {args.noise:g}")
    options.check_integrator_tol(args.tol)
    project_path = Path(args.project)
    project = api.load_project(project_path, check_files=False)
    problem = api.load_problem(project, force=args.force, simulation=True,
                               integrator=args.integrator,
                               progress=lambda label: progress_factory(label, not args.quiet))
    folder = Path(args.output_dir) if args.output_dir else project_path.parent
    if not api.is_joint(problem):
        return 0, "\n".join(_simulate(args, problem, folder / f"{project_path.stem}.sim.plot",
                                      f"project {project_path.name}", args.write_measurements))
    lines = []
    for index, part in enumerate(problem.parts):
        target = args.write_measurements and str(Path(args.write_measurements) / part.name)
        # each experiment its own noise: the seed of experiment i is seed + i * EXPERIMENT_SEEDS
        own = argparse.Namespace(**{**vars(args), "seed": args.seed + index * EXPERIMENT_SEEDS})
        lines += _simulate(own, part.problem,
                           folder / f"{project_path.stem}.{part.name}.sim.plot",
                           f"project {project_path.name}, experiment {part.name}", target)
    return 0, "\n".join(lines)


def _simulate(args, problem, plot_path: Path, what: str, measurements) -> list[str]:
    """Simulate one project's problem: its .sim.plot (and gnuplot script),
    and its synthetic measurements in the folder ``measurements``."""
    from qfit import api
    from qfit.atomic import write_text_atomic
    from qfit.io.plotfile import format_plot_trajectory

    simulation = api.simulate(problem, rtol=args.tol)
    title = f"{what}, model {problem.project.model}, simulation"
    write_text_atomic(plot_path, format_plot_trajectory(simulation.trajectory, title))
    lines = [f"wrote {plot_path}"]
    if args.gnuplot:
        from qfit.io.gnuplot import write_gnuplot

        lines.append(f"wrote {write_gnuplot(simulation.trajectory, plot_path, title)}")
    if measurements:
        target = Path(measurements)
        if args.format == "csv":
            data = simulation.measurement_series(problem, noise=args.noise, seed=args.seed,
                                                 table=True)
            for path, n in api.write_measurement_tables(problem, data, target):
                lines.append(f"wrote {path} ({n} channel{'s' if n != 1 else ''})")
        else:
            data = simulation.measurements(problem, noise=args.noise, seed=args.seed)
            for path, n in api.write_measurements(problem, data, target):
                lines.append(f"wrote {path} ({n} samples)")
    return lines
