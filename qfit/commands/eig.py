"""``qfit eig project.qfp``: eigenvalues along the trajectory (seed 5.5.1-5.5.2).

The model is integrated over the horizon -- with the project's initial values
and parameters, or with ``--from-fit`` from the fitted shooting nodes and
parameters of the restart file a fit wrote -- and linearised at ``--times``
equidistant times t_0 = 0 .. t_N-1 = T (central differences,
:func:`qfit.analysis.eig.linearize`; the state steps are scaled by the
project's ``sca`` column, the mode is read off the state).  Eigenvalues of
all times are clustered (:func:`qfit.analysis.eig.summarize`) and reported as
in the seed's Tab. 5.6/5.7: per cluster of complex pairs the range of the
eigenfrequency f_e = |Im lambda| / 2 pi and of the damping factor
D = -Re lambda / |lambda|, per cluster of real eigenvalues the range of the
decay constant t = -1/lambda (5.53).

``<stem>.eig.yaml`` (beside the project, or in ``-o DIR``) is described in
:mod:`qfit.io.eigfile`.
"""

from __future__ import annotations

import math
from pathlib import Path

from qfit.commands import options
from qfit.errors import OptionError, QfitError

HELP = ("eigenvalues of the model linearised along the simulated (or fitted) trajectory: "
        "eigenfrequencies, damping factors, decay constants; writes PROJECT.eig.yaml")

DEFAULT_TIMES = 100


def parents() -> list:
    return [options.project(), options.force(),
            options.output_dir("folder for PROJECT.eig.yaml (default: beside the project)"),
            options.integrator_tol(), options.integrator_choice()]


def add_arguments(parser) -> None:
    parser.add_argument("--times", type=int, default=DEFAULT_TIMES, metavar="N",
                        help=f"linearise at N equidistant times over the horizon, both ends "
                        f"included (default {DEFAULT_TIMES})")
    parser.add_argument("--from-fit", action="store_true",
                        help="use the fitted parameters and shooting nodes of the restart file "
                        "PROJECT.restart.json that 'qfit PROJECT.qfp' wrote (looked for in -o "
                        "DIR, else beside the project)")
    parser.add_argument("--gap", type=float, default=1.3, metavar="RATIO",
                        help="a ratio larger than RATIO between neighbouring frequencies "
                        "(decay rates) starts a new cluster (default 1.3)")


def _check_options(args) -> None:
    if not 1 <= args.times <= 100_000:
        raise OptionError(f"--times must lie in 1..100000, got {args.times}")
    options.check_integrator_tol(args.tol)
    if not args.gap > 1:
        raise OptionError(f"--gap must be > 1, got {args.gap:g}")


def _g(v: float) -> str:
    """Four significant digits, as the seed's tables."""
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:.4g}"


def _range(lo: float, hi: float) -> str:
    a, b = _g(lo), _g(hi)
    return a if a == b else f"{a} - {b}"


def _pair(z: complex) -> str:
    return f"{_g(z.real)} +- {_g(abs(z.imag))}i"


def format_table(summary) -> str:
    lines = []
    number = 1
    if summary.oscillations:
        rows = [("", "lowest", "highest", "D [-]", "f_e [Hz]")]
        for c in summary.oscillations:
            rows.append((f"({number})", _pair(c.lowest), _pair(c.highest),
                         _range(*c.damping), _range(*c.frequency_hz)))
            number += 1
        lines += _columns(rows)
    if summary.real:
        if lines:
            lines.append("")
        rows = [("", "lowest", "highest", "t [s]", "")]
        for c in summary.real:
            lo, hi = c.eigenvalue
            rows.append((f"({number})", _g(lo), _g(hi), _range(*c.decay_constant_s), ""))
            number += 1
        lines += _columns(rows)
    return "\n".join(line.rstrip() for line in lines) if lines else "no eigenvalues"


def _columns(rows) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return ["  ".join(cell.rjust(w) if i else cell.ljust(w)
                      for i, (cell, w) in enumerate(zip(r, widths))) for r in rows]


def run(args, progress_factory) -> tuple[int, str]:
    import numpy as np

    from qfit import api
    from qfit.io.eigfile import write_eig

    _check_options(args)

    project_path = Path(args.project)
    project = api.load_project(project_path, check_files=False)
    problem = api.load_problem(project, force=args.force, simulation=True,
                               integrator=args.integrator,
                               progress=lambda label: progress_factory(label, not args.quiet))
    folder = Path(args.output_dir) if args.output_dir else project_path.parent
    restart = None
    source = "simulated with the initial values"
    if args.from_fit:
        from qfit.io.restart import read_restart

        candidates = [folder / f"{project_path.stem}.restart.json"]
        if args.output_dir:
            candidates.append(project_path.parent / f"{project_path.stem}.restart.json")
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise QfitError(f"{candidates[0]}: no fit results to analyse; run "
                            f"'qfit {project_path}' first, or drop --from-fit")
        restart = read_restart(found, advice=f"run 'qfit {project_path}' again to rewrite it, "
                                             f"or drop --from-fit")
        source = f"fitted ({found.name})"
    times = (np.linspace(0.0, project.horizon, args.times) if args.times > 1 else np.zeros(1))
    lin, summary = api.eig(problem, times, rtol=args.tol, restart=restart, gap=args.gap)
    header = (f"qfit eig: project {project_path.name}, model {project.model}, "
              f"{args.times} time{'s' if args.times != 1 else ''} in {project.start:g} .. "
              f"{project.end:g} s, "
              f"trajectory {source}")
    path = folder / f"{project_path.stem}.eig.yaml"
    write_eig(path, header, lin, summary)
    text = "\n".join([header, "", format_table(summary), "", f"wrote {path}"])
    return 0, text
