"""A project's files, carried to a worker that shares no file system.

:meth:`ProblemShipment.from_project` reads the project file and every file
it reads (the inputs of ``qfit deps``: data files, ``file:channel`` files,
a ``models/x.py:Class`` model file) as bytes, each named by its path
relative to the deepest folder that holds them all, so that the project's
relative names (``../measurements/x.txt``) resolve the same way in the
worker's private folder.  A name the project gives as an absolute path is
pointed at the shipped copy when the worker loads the project.

:meth:`ProblemShipment.problem` writes the files into a temporary folder,
loads the Problem with :func:`qfit.api.load_problem`, removes the folder,
and keeps the Problem per process under the shipment's content digest, so
that a worker builds each project once however many of its tasks it runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import tempfile
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from qfit.errors import QfitError

#: projects a worker process keeps built (a batch ships each project once;
#: a multistart or profile ships one project to many tasks)
KEPT_PROBLEMS = 4

_built: OrderedDict = OrderedDict()


@dataclass(frozen=True)
class ProblemShipment:
    """The project file (``files[0]``) and the files it reads, as
    ``(relative path, bytes)``; ``name`` is the project file's path as given."""

    name: str
    files: tuple[tuple[str, bytes], ...]
    absolute: tuple[tuple[str, str], ...] = ()   # absolute name in the project -> relative path

    @classmethod
    def from_project(cls, path) -> "ProblemShipment":
        from qfit.api import load_project
        from qfit.commands.deps import inputs

        project = load_project(Path(path))
        paths = [Path(os.path.normpath(os.path.abspath(p))) for p in inputs(project)]
        root = Path(os.path.commonpath([str(p.parent) for p in paths]))
        files = []
        for p in paths:
            try:
                files.append((p.relative_to(root).as_posix(), p.read_bytes()))
            except OSError as exc:
                raise QfitError(f"{p}: cannot read the file to ship it ({exc.strerror})") from None
        absolute = tuple((name, Path(os.path.normpath(name)).relative_to(root).as_posix())
                         for name in _absolute_names(project))
        return cls(str(path), tuple(files), absolute)

    @property
    def digest(self) -> str:
        hasher = hashlib.sha256()
        for relative, content in self.files:
            hasher.update(relative.encode("utf-8", "surrogateescape") + b"\0")
            hasher.update(len(content).to_bytes(8, "little") + content)
        return hasher.hexdigest()

    @property
    def size(self) -> int:
        """Bytes of file content carried."""
        return sum(len(content) for _, content in self.files)

    def problem(self):
        """The Problem, built once per process (module doc)."""
        key = self.digest
        if key in _built:
            _built.move_to_end(key)
            return _built[key]
        problem = self._build()
        _built[key] = problem
        while len(_built) > KEPT_PROBLEMS:
            _built.popitem(last=False)
        return problem

    def _build(self):
        from qfit import api

        with tempfile.TemporaryDirectory(prefix="qfit-shipment-") as folder:
            root = Path(folder)
            for relative, content in self.files:
                target = root / relative
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(content)
            project = api.load_project(root / self.files[0][0], check_files=False)
            moved = {name: str(root / relative) for name, relative in self.absolute}
            relocated = _relocated(project, moved)
            problem = api.load_problem(relocated)
        if relocated is not project and not hasattr(project, "projects") \
                and relocated.model != project.model:
            # the results name the model as the project file does
            bound = dataclasses.replace(problem.bound, project=dataclasses.replace(
                problem.project, model=project.model))
            problem = dataclasses.replace(problem, bound=bound)
        return problem


def _absolute_names(project) -> list[str]:
    from qfit.commands.deps import model_file

    if hasattr(project, "projects"):   # a joint project: its experiments' names
        return sorted({name for p in project.projects for name in _absolute_names(p)})

    names = [row.data_file for row in (*project.controls, *project.outputs)
             if Path(row.data_file).is_absolute()]
    model = model_file(project)
    spec_file = project.model.strip().rpartition(":")[0]
    if model is not None and Path(spec_file).is_absolute():
        names.append(spec_file)
    return sorted(set(names))


def _relocated(project, moved: dict[str, str]):
    """``project`` with the absolute file names of ``moved`` replaced."""
    if not moved:
        return project
    if hasattr(project, "projects"):   # a joint project
        return dataclasses.replace(project, projects=tuple(_relocated(p, moved)
                                                           for p in project.projects))

    def row_moved(row):
        if row.data_file not in moved:
            return row
        channel = f":{row.channel}" if row.channel is not None else ""
        return dataclasses.replace(row, file=moved[row.data_file] + channel)

    spec_file, colon, cls = project.model.strip().rpartition(":")
    model = moved[spec_file] + colon + cls if spec_file in moved else project.model
    return dataclasses.replace(project, model=model,
                               controls=tuple(map(row_moved, project.controls)),
                               outputs=tuple(map(row_moved, project.outputs)))
