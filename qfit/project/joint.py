"""Joint projects: several experiments (drives) fitted together.

A joint project file is an ordinary ``.qfp`` with an ``experiments`` block
(columns ``name file``) that lists experiment project files, relative to the
joint file, beside its ``model`` key and a ``params`` block.  Each experiment
file is a complete project that fits on its own.  Loading a joint file
(:func:`load_joint`) reads every experiment file and makes the experiments'
projects as the joint fit uses them:

* a parameter row of the joint file is **shared**: its init, bounds, prior,
  scale and fix flag replace the rows of the same name in the experiments;
* a parameter row that only an experiment's ``params`` block has is
  **local** to that experiment (estimated per experiment when free);
* everything else (timing, shooting grid, states, controls, outputs and
  their data, nstop, weights, delays and offsets) is the experiment's own.

Errors point at their line: duplicate experiment names, a missing file, the
same file listed twice, an experiment that is itself a joint project, or one
whose model differs from the joint file's.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path

from qfit.errors import shown
from qfit.project.types import Experiment, JointFile, Project

#: experiment names become part of labels (``c_roll[coast]``) and of file
#: names (``joint.coast.plot``, folders of measurements): one word without
#: brackets, dots or slashes
_NAME = re.compile(r"[A-Za-z0-9_+-]+")


@dataclass(frozen=True, eq=False)
class JointProject:
    """A joint project: its file and each experiment's project with the
    shared rows in place (in the order of the ``experiments`` block)."""

    file: JointFile
    projects: tuple[Project, ...]

    @property
    def path(self) -> Path:
        return self.file.path

    @property
    def model(self) -> str:
        return self.file.model

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(row.name for row in self.file.experiments)

    @property
    def shared(self) -> tuple[str, ...]:
        """The names of the shared parameters, in the joint file's order."""
        return tuple(row.name for row in self.file.params)

    def error(self, row, column, message):
        return self.file.error(row, column, message)


def load_joint(file: JointFile, check_files: bool = True) -> JointProject:
    """The experiments of ``file`` loaded and merged (module doc)."""
    _LOADING.add(file.path.resolve())
    try:
        return JointProject(file=file, projects=_experiment_projects(file, check_files))
    finally:
        _LOADING.discard(file.path.resolve())


#: the joint files being loaded (a joint file among its own experiments is a cycle)
_LOADING: set = set()


def _experiment_projects(file: JointFile, check_files: bool) -> tuple[Project, ...]:
    from qfit.project import load_project

    seen_names: dict[str, int] = {}
    seen_files: dict[Path, Experiment] = {}
    projects = []
    for row in file.experiments:
        _check_name(file, row, seen_names)
        path = file.resolve(row.file)
        if path.is_dir():
            raise file.error(row, "file", f"experiment file {shown(row.file)} of experiment "
                             f"'{row.name}' is a folder; name the project file in it")
        if not path.is_file():
            raise file.error(row, "file", f"experiment file {shown(row.file)} of experiment "
                             f"'{row.name}' not found (paths are relative to the joint file)")
        key = path.resolve()
        if key in _LOADING:
            raise file.error(row, "file", f"experiment '{row.name}': {shown(row.file)} is a "
                             "joint project that lists this one (or itself): list single "
                             "projects here")
        if key in seen_files:
            raise file.error(row, "file", f"experiment '{row.name}' lists the file "
                             f"{shown(row.file)} of experiment '{seen_files[key].name}' again")
        seen_files[key] = row
        project = load_project(path, check_files=check_files)
        if not isinstance(project, Project):
            raise file.error(row, "file", f"experiment '{row.name}': {shown(row.file)} is a "
                             "joint project itself; list its experiments here instead")
        _check_model(file, row, project)
        projects.append(_with_shared_rows(project, file))
    return tuple(projects)


def _check_name(file: JointFile, row: Experiment, seen: dict[str, int]) -> None:
    if not _NAME.fullmatch(row.name):
        raise file.error(row, "name", f"experiment name {shown(row.name)} may hold only "
                         "letters, digits and _ + - (it becomes part of labels such as "
                         "c_roll[coast] and of file names such as joint.coast.plot)")
    if row.name in seen:
        raise file.error(row, "name", f"experiment name '{row.name}' is used twice (first as "
                         f"experiment {seen[row.name]})")
    seen[row.name] = row.number


def model_identity(spec: str, base_dir: Path) -> str:
    """What a ``model`` key names, comparable across folders: a built-in or
    entry-point name as is, ``file.py:Class`` with the file's resolved path."""
    if ":" in spec:
        file, _, cls = spec.rpartition(":")
        if file.endswith(".py"):
            return f"{(base_dir / file).resolve()}:{cls}"
    return spec


def _check_model(file: JointFile, row: Experiment, project: Project) -> None:
    if model_identity(project.model, project.base_dir) != model_identity(file.model,
                                                                        file.base_dir):
        raise file.error(row, "file", f"experiment '{row.name}' uses model "
                         f"{shown(project.model)} but the joint project's model is "
                         f"{shown(file.model)}; all experiments share one model")


def _with_shared_rows(project: Project, file: JointFile) -> Project:
    """The experiment's project with the joint file's parameter rows in place
    of its rows of the same names (their numbers the experiment's)."""
    shared = {row.name: row for row in file.params}
    params = tuple(replace(shared[row.name], number=row.number) if row.name in shared else row
                   for row in project.params)
    return replace(project, params=params)


def validate_joint(file: JointFile) -> None:
    """Checks of the joint file's own rows (those of the experiments run when
    each experiment file is loaded)."""
    from qfit.project.validate import MAX_PATH_CHARS, check_integrator, check_unknown_rows

    if len(file.model) > MAX_PATH_CHARS:
        raise file.error_at(file.model_span, f"the model is {len(file.model)} characters long "
                            f"(at most {MAX_PATH_CHARS})")
    check_unknown_rows(file, "parameter", file.params)
    if file.integrator is not None:
        check_integrator(file)
    for row in file.experiments:
        if "\0" in row.file or len(row.file) > MAX_PATH_CHARS:
            raise file.error(row, "file", f"the file name of experiment '{row.name}' is not "
                             f"a file name: {shown(row.file[:80])}")


__all__ = ["JointProject", "load_joint", "validate_joint", "model_identity"]
