"""``qfit check project.qfp``: parse, validate, bind model and data, summarise."""

from __future__ import annotations

from qfit.commands import options


HELP = "parse and validate a project, load its data, print a summary"


def parents() -> list:
    return [options.project(), options.force()]


def add_arguments(parser) -> None:
    """check takes only the shared options"""


def _free_fixed(flags) -> str:
    flags = list(flags)
    return f"{sum(1 for f in flags if not f)} free, {sum(1 for f in flags if f)} fixed"


def summary(bound, problem=None) -> str:
    """The summary of a :class:`qfit.bind.BoundProject`, with the residuals
    of each output when the ``problem`` built from it is given."""
    project = bound.project
    model = bound.model
    lines = [
        f"project  {project.path}",
        f"model    {project.model} ({model.n_states} states, {model.n_params} params, "
        f"{model.n_controls} controls, {model.n_outputs} outputs"
        + (f", {model.n_switches} switches)" if model.n_switches else ")"),
        f"horizon  {project.start:g} .. {project.end:g} s in {len(project.timing)} time slice"
        f"{'s' if len(project.timing) != 1 else ''}, {project.n_intervals} shooting intervals",
        f"states   {_free_fixed(s.fix for s in project.states)}",
        f"params   {_free_fixed(p.fix for p in project.params)}",
        f"delays   {_free_fixed(g.delay_fix for g in project.geometry)}",
        f"offsets  {_free_fixed(g.offset_fix for g in project.geometry)}",
        f"fitted   {sum(o.use for o in project.outputs)} of {len(project.outputs)} outputs",
    ]
    n_residuals = {}
    if problem is not None:
        n_residuals = {r.output: (len(r.tau), r.used) for r in problem.residual_sets}
        nstop = project.objective.nstop
        grid = ("every sample" if project.residual_grid == "samples" and nstop == 0
                else f"nstop {nstop} per interval on the {project.residual_grid} grid")
        lines.append(f"residuals {problem.n_residuals} in the objective ({grid})")
    lines.append("data")
    rows = [("control", c, s) for c, s in zip(project.controls, bound.controls)]
    rows += [("output", o, s) for o, s in zip(project.outputs, bound.outputs)]
    width = max((len(r[1].name) for r in rows), default=0)
    for index, (kind, row, series) in enumerate(rows):
        if series is None:  # an output without data (qfit simulate makes it)
            continue
        n_missing = int((series.values != series.values).sum())
        missing = f", {n_missing} missing" if n_missing else ""
        rate = (f"at {series.spacing:g} s" if series.regular else "at their own times")
        rate += " (times from the file)" if series.timed else ""
        gain = f", gain {row.gain:g}" if row.gain != 1 else ""
        lines.append(f"  {kind:7s} {row.name:{width}s}  {row.file}: {series.n_samples} samples "
                     f"{rate}{missing}, {series.t_start + project.t0:g} .. {series.t_end + project.t0:g} s{gain} "
                     f"(horizon {project.horizon_text()})"
                     + _residual_count(n_residuals.get(index - len(project.controls))))
    return "\n".join(lines)


def _residual_count(count) -> str:
    if count is None:
        return ""
    n, used = count
    return f", {n} residual{'s' if n != 1 else ''}" + ("" if used else " (not fitted)")


def run(args, progress_factory) -> tuple[int, str]:
    """Exit status and the text to print."""
    from qfit import api

    progress = lambda label: progress_factory(label, not args.quiet)   # noqa: E731
    project = api.load_project(args.project)
    if api.is_joint(project):
        return 0, joint_summary(project, args.force, progress)
    bound = api.bind(project, force=args.force, progress=progress)
    problem = api.check_model(bound)
    return 0, summary(bound, problem)


def joint_summary(joint, force: bool, progress) -> str:
    """The summary of a joint project: its unknowns, then each experiment's."""
    from qfit import api

    problem = api.load_problem(joint, force=force, progress=progress, simulation=True)
    problem.try_model()
    problems = [part.problem for part in problem.parts]
    bounds = [own.bound for own in problems]
    shared = [u for u in problem.unknowns if u.experiment is None]
    lines = [f"project  {joint.path} (joint: {len(joint.projects)} experiments)",
             f"model    {joint.model}",
             f"shared   {_free_fixed(u.fixed for u in shared)} parameters",
             f"unknowns {len(problem.y_order)} estimated in all "
             f"({len(problem.unknowns) - len(shared)} unknowns of the experiments' own, fixed ones too)"]
    for name, row, bound, own in zip(joint.names, joint.file.experiments, bounds, problems):
        lines += ["", f"experiment {name} ({row.file})"]
        lines += ["  " + line for line in summary(bound, own).split("\n")]
    return "\n".join(lines)
