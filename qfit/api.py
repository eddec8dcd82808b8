"""qfit's public API: what the commands do, callable from Python.

The data flow is the README's: a project file is parsed and validated
(:func:`load_project`), bound to its model and measurements and laid out as
an estimation :class:`~qfit.fit.problem.Problem` (:func:`load_problem`),
fitted (:func:`fit`) into a :class:`~qfit.fit.result.FitResult`, and written
(:func:`write_results`).  :func:`simulate` integrates the project's initial
values over the horizon, :func:`eig` linearises the model along the
simulated or fitted trajectory (seed 5.5).

    >>> import qfit.api as qfit
    >>> problem = qfit.load_problem("projects/small_powertrain.qfp")
    >>> result = qfit.fit(problem)
    >>> result.unknown("delay(z_v_wh)").value
    >>> paths = qfit.result_paths("projects/small_powertrain.qfp", "out")
    >>> qfit.write_results(result, problem, paths)

The commands in :mod:`qfit.commands` parse arguments, call these functions
and format what they return; they do no numerics of their own.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from qfit.fit.driver import FitOptions, StartPoint
from qfit.fit.problem import Problem
from qfit.fit.result import FitResult, Trajectory
from qfit.fit.start import START_CHOICES
from qfit.io.paths import result_paths

__all__ = ["FitOptions", "START_CHOICES", "Problem", "FitResult", "Simulation",
           "load_project", "load_model", "bind", "check_model", "load_problem", "fit",
           "observed_states", "result_paths", "write_results", "simulate",
           "write_measurements", "write_measurement_tables", "eig", "StartPoint", "multistart",
           "profile_optimum", "profile_tasks", "loaded_problem", "profile_side", "profiles",
           "profile_document", "is_joint", "experiment_names"]


def load_project(path, check_files: bool = True):
    """The parsed and validated project file (:class:`qfit.project.types.Project`)."""
    from qfit.project import load_project as parse

    return parse(path, check_files=check_files)


def load_model(spec: str, base_dir="."):
    """The model that a project's ``model = spec`` line names, with
    ``base_dir`` in place of the project's folder
    (:func:`qfit.models.registry.load_model`; raises ModelError)."""
    from qfit.models.registry import load_model as load

    return load(spec, Path(base_dir))


def bind(path_or_project, *, force: bool = False, progress=None, simulation: bool = False):
    """The project bound to its model and measurements
    (:class:`qfit.bind.BoundProject`); the arguments as for :func:`load_problem`."""
    from qfit.bind import bind as bind_project

    project = path_or_project
    if isinstance(project, (str, Path)):
        project = load_project(project, check_files=not simulation)
    return bind_project(project, force=force, progress=progress,
                        outputs_required=not simulation)


def check_model(bound) -> Problem:
    """Evaluate the bound project's model once at its initial values
    (:func:`qfit.fit.simulation.try_model`; raises ModelError) and return
    the problem it was tried on."""
    from qfit.fit.problem import build_problem
    from qfit.fit.simulation import try_model

    problem = build_problem(bound, require_outputs=False)
    try_model(problem)
    return problem


def load_problem(path_or_project, *, force: bool = False, progress=None,
                 simulation: bool = False, integrator: str | None = None) -> Problem:
    """The estimation problem of a project: model and data bound, unknowns
    and residuals laid out.  ``force`` rebuilds the data cache; ``progress``
    is the callback factory of :func:`qfit.bind.bind`.  With ``simulation``
    output data files may be missing (they carry no residuals then).
    ``integrator`` overrides the project's stepper (None: the project's)."""
    from dataclasses import replace

    from qfit.fit.problem import build_problem

    project = path_or_project
    if isinstance(project, (str, Path)):
        project = load_project(project, check_files=not simulation)
    if is_joint(project):
        from qfit.fit.joint import build_joint_problem

        bounds = [bind(p, force=force, progress=progress, simulation=simulation)
                  for p in project.projects]
        problem = build_joint_problem(project, bounds, require_outputs=not simulation)
    else:
        bound = bind(project, force=force, progress=progress, simulation=simulation)
        problem = build_problem(bound, require_outputs=not simulation)
    if integrator is None:
        return problem
    return problem.with_integrator(integrator) if is_joint(problem) \
        else replace(problem, integrator=integrator)


def experiment_names(project) -> tuple[str, ...]:
    """The experiments of a joint project, in order (none for one project)."""
    return tuple(getattr(project, "names", ()))


def is_joint(project_or_problem) -> bool:
    """Whether a loaded project (or problem) is a joint one of several experiments."""
    from qfit.fit.joint import JointProblem
    from qfit.project.joint import JointProject

    return isinstance(project_or_problem, (JointProject, JointProblem))


def fit(problem: Problem, options: FitOptions | None = None, *, restart: dict | None = None,
        on_iteration=None, on_phase=None, start: StartPoint | None = None) -> FitResult:
    """Fit the problem from its initial guesses, or from ``restart`` (the dict
    of :func:`qfit.io.restart.read_restart`).  ``on_iteration(info)`` is
    called after every Gauss–Newton iteration, ``on_phase(label)`` as each
    phase of the work begins.  ``options.start`` chooses the start nodes
    without a restart (:data:`START_CHOICES`).  ``start`` gives other start
    values, pins unknowns at values (a profile's points) or warm-starts
    from a previous solution's ``nodes`` and ``q`` (:class:`StartPoint`)."""
    from qfit.fit.driver import fit_problem

    return fit_problem(problem, options or FitOptions(), restart=restart,
                       on_iteration=on_iteration, on_phase=on_phase, start=start)


def observed_states(problem: Problem, options: FitOptions | None = None) -> dict[str, str]:
    """Output name -> the state it observes, for the outputs with data that
    ``FitOptions(start="data")`` starts nodes from: declared by the model's
    ``observes`` or detected as affine in one state (:mod:`qfit.fit.start`)."""
    from qfit.fit.start import initial_nodes, observing_outputs

    options = options or FitOptions()
    q = problem.q_init
    reference = initial_nodes(problem, q, options.rtol, options.rtol)
    observing = observing_outputs(problem, q, reference)
    model = problem.model
    return {model.outputs[rs.model_output]: model.states[observing[rs.model_output]]
            for rs in problem.residual_sets if rs.model_output in observing}


def write_results(result: FitResult, problem: Problem, paths: dict[str, Path]) -> list[Path]:
    """Write the result files to ``paths`` (:func:`result_paths`) as one set
    that carries one run id (:mod:`qfit.io.resultset`); returns the .m,
    .yaml, .plot and .residuals paths."""
    from qfit.io.resultset import write_result_set

    if result.experiments and not any(key.startswith("plot:") for key in paths):
        raise ValueError("a joint result needs the paths of result_paths(..., experiments=)")
    return write_result_set(result, problem.labels, paths)


@dataclass(frozen=True, eq=False)
class Simulation:
    """A forward simulation: the .plot trajectory and the integrator's solution."""

    trajectory: Trajectory
    solution: object

    def measurements(self, problem: Problem, noise: float = 0.0, seed: int = 0) -> dict:
        """Synthetic measurements {project output index: values}
        (:func:`qfit.simulate.synthetic_measurements`)."""
        from qfit.simulate import synthetic_measurements

        return synthetic_measurements(problem.bound, self.solution, noise=noise, seed=seed)

    def measurement_series(self, problem: Problem, noise: float = 0.0, seed: int = 0,
                           table: bool = False) -> dict:
        """Synthetic measurements {project output index: (times, values)};
        a ``table`` starts at t0 (:func:`qfit.simulate.synthetic_series`)."""
        from qfit.simulate import synthetic_series

        return synthetic_series(problem.bound, self.solution, noise=noise, seed=seed,
                                table=table)


def write_measurements(problem: Problem, data: dict, folder) -> list[tuple[Path, int]]:
    """Write measurements {project output index: values} into ``folder``,
    one value per line, each in a file named as the last part of the
    output's ``file`` column; returns (path, number of samples)."""
    from qfit.atomic import write_text_atomic
    from qfit.errors import OptionError
    from qfit.simulate import format_series

    outputs = problem.project.outputs
    for i in data:
        if outputs[i].channel is not None:
            raise OptionError(f"output '{outputs[i].name}' reads channel "
                              f"'{outputs[i].channel}' of {outputs[i].data_file}; write its "
                              "measurements as a table with --format csv")
    names = {i: Path(outputs[i].data_file).name for i in data}
    seen = {}
    for i, name in names.items():
        if name in seen:
            raise OptionError(f"outputs '{outputs[seen[name]].name}' and '{outputs[i].name}' "
                              f"both name a file {name}; --format csv writes them as columns "
                              "of one table")
        seen[name] = i
    written = []
    for i, values in data.items():
        path = Path(folder) / names[i]
        write_text_atomic(path, format_series(values))
        written.append((path, len(values)))
    return written


def write_measurement_tables(problem: Problem, data: dict, folder) -> list[tuple[Path, int]]:
    """Write measurements {project output index: (times, values)} into
    ``folder`` as CSV tables with a time column ``t``: the outputs that name
    a channel of a ``.csv`` file go into a file of that name under their
    channel names (so the project reads them back), every other output into
    ``<project>.csv`` under its output name.  Returns (path, number of
    rows)."""
    from qfit.io.csvdata import write_csv

    project = problem.project
    tables: dict[str, list] = {}
    for i, (times, values) in data.items():
        row = project.outputs[i]
        if row.channel is not None and Path(row.data_file).suffix.lower() == ".csv":
            name, column = Path(row.data_file).name, row.channel
        else:
            name, column = f"{project.path.stem}.csv", row.name
        tables.setdefault(name, []).append((column, times, values))
    written = []
    for name, columns in tables.items():
        path = Path(folder) / name
        write_csv(path, columns)
        written.append((path, len(columns)))
    return written


def simulate(problem: Problem, rtol: float = 1e-8, per_interval: int = 1000) -> Simulation:
    """Integrate from the project's initial values with its parameters over the horizon."""
    from qfit.simulate import simulate as run

    trajectory, solution = run(problem, rtol=rtol, per_interval=per_interval)
    return Simulation(trajectory, solution)


def eig(problem: Problem, times, rtol: float = 1e-8, restart: dict | None = None,
        gap: float = 1.3):
    """(Linearization, EigSummary) of the model along the trajectory at ``times``:
    simulated from the initial values, or with ``restart`` from the fitted
    nodes and parameters (:mod:`qfit.analysis.eig`)."""
    from qfit.analysis.eig import eig_analysis
    from qfit.simulate import states_along

    x, p = states_along(problem, times, rtol, restart)
    u = problem.control(times) if problem.control is not None else None
    return eig_analysis(problem.model, times, x, p, u, scale=problem.s_scale, gap=gap)


def multistart(problem: Problem, shipment, options: FitOptions | None = None,
               n_starts: int = 20, seed: int = 0, *, pool, on_result=None):
    """Fits of ``problem`` from the project's start and ``n_starts - 1``
    Latin-hypercube starts within the bounds, as tasks of ``pool`` (a
    :class:`qfit.parallel.Executor`, whose workers rebuild the problem from
    ``shipment``, a :class:`qfit.parallel.ProblemShipment`), and the
    distinct optima they reach (:class:`qfit.analysis.multistart.Multistart`).
    ``on_result(index, outcome)`` is called as each start's fit finishes."""
    from qfit.analysis.multistart import run_multistart

    return run_multistart(problem, shipment, options or FitOptions(), n_starts, seed, pool,
                          on_result=on_result)


def profile_optimum(result: FitResult, problem: Problem, level: float | None = None,
                    restart: dict | None = None):
    """The optimum profiles start from (:class:`qfit.analysis.profile.Optimum`);
    with ``restart`` (a read restart file) its nodes and q replace the result's."""
    from dataclasses import replace

    from qfit.analysis.profile import optimum_of
    from qfit.fit.start import restart_point

    if restart is not None:
        s, q = restart_point(problem, restart)
        result = replace(result, nodes=s, q=q)
    return optimum_of(result, problem, level)


def profile_tasks(source, optimum, labels, *, points: int, kkt_tol: float, rtol: float,
                  max_iter: int = 100, time_limit: float | None = None):
    """One task per side of the profile of each unknown of ``labels``
    (:func:`qfit.analysis.profile.side_tasks`); ``source`` is the problem
    the workers fit (:func:`loaded_problem` or a ProblemShipment)."""
    from qfit.analysis.profile import side_tasks

    return side_tasks(source, optimum, labels, points=points, kkt_tol=kkt_tol, rtol=rtol,
                      max_iter=max_iter, time_limit=time_limit)


def loaded_problem(problem: Problem):
    """The loaded problem as the source of in-process profile tasks (the
    other source is a :class:`qfit.parallel.ProblemShipment`)."""
    from qfit.analysis.profile import LoadedProblem

    return LoadedProblem(problem)


def profile_side(task):
    """Run one side of a profile (a task of :func:`profile_tasks`)."""
    from qfit.analysis.profile import run_side

    return run_side(task)


def profiles(optimum, labels, sides):
    """The profiles of ``labels`` from their sides' outcomes, with intervals and flags."""
    from qfit.analysis.profile import profiles_of

    return profiles_of(optimum, labels, sides)


def profile_document(optimum, profiles) -> dict:
    """The contents of PROJECT.profile.yaml."""
    from qfit.analysis.profile import profile_document as document

    return document(optimum, profiles)
