"""``qfit simulate project.qfp``: forward simulation, .plot, synthetic data."""

from __future__ import annotations

import math
from pathlib import Path

from qfit.bind import bind
from qfit.commands import options
from qfit.errors import OptionError
from qfit.project import load_project


HELP = ("integrate with the initial values, write PROJECT.sim.plot and optionally synthetic "
        "measurements")


def parents() -> list:
    return [options.project(), options.force(),
            options.output_dir("folder for PROJECT.sim.plot (default: beside the project)"),
            options.integrator_tol()]


def add_arguments(simulate) -> None:
    simulate.add_argument("--write-measurements", metavar="DIR",
                          help="write synthetic measurement files (named as in the outputs "
                          "block) into DIR")
    simulate.add_argument("--noise", type=float, default=0.0, metavar="REL",
                          help="Gaussian noise, standard deviation REL times the signal's "
                          "peak-to-peak range (default 0)")
    simulate.add_argument("--seed", type=int, default=0, help="random seed for the noise")


def run(args, progress_factory) -> tuple[int, str]:
    from qfit.atomic import write_text_atomic
    from qfit.io.plotfile import format_plot_trajectory
    from qfit.simulate import format_series, simulate, synthetic_measurements

    if not (args.noise >= 0 and math.isfinite(args.noise)):
        raise OptionError(f"--noise must be a finite number >= 0, got {args.noise:g}")
    if not (0 < args.tol < 1):
        raise OptionError(f"-t (integrator tolerance) must lie in (0, 1), got {args.tol:g}")
    project_path = Path(args.project)
    project = load_project(project_path, check_files=False)
    bound = bind(project, force=args.force, outputs_required=False,
                 progress=lambda label: progress_factory(label, not args.quiet))
    trajectory, sol = simulate(bound, rtol=args.tol)
    folder = Path(args.output_dir) if args.output_dir else project_path.parent
    plot_path = folder / f"{project_path.stem}.sim.plot"
    write_text_atomic(plot_path, format_plot_trajectory(
        trajectory, f"project {project_path.name}, model {project.model}, simulation"))
    lines = [f"wrote {plot_path}"]
    if args.write_measurements:
        target = Path(args.write_measurements)
        data = synthetic_measurements(bound, sol, noise=args.noise, seed=args.seed)
        for i, values in data.items():
            path = target / project.outputs[i].file
            write_text_atomic(path, format_series(values))
            lines.append(f"wrote {path} ({len(values)} samples)")
    return 0, "\n".join(lines)
