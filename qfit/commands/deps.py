"""``qfit deps project.qfp``: make rules for a project, like ``gcc -M``.

Prints one rule whose targets are the result files the fit writes
(``PROJECT.m PROJECT.plot PROJECT.yaml``, beside the project or in ``-o DIR``,
named exactly as ``qfit -o DIR project.qfp`` names them) and whose
prerequisites are the fit's inputs: the project file, every control and
output data file, and the model file when the model is given as
``file.py:Class``.  For a joint project the targets have one
``PROJECT.<experiment>.plot`` per experiment, and the prerequisites are the
joint file and every experiment's file, data files and model file, so make
refits when one drive changes.  Paths are relative to the current folder when the
project path is (they are joined as the fit joins them).

``--depfile FILE`` writes the rules to FILE atomically instead of printing
them and lists FILE among the targets, so make remakes it when an input
changes (gcc's -MD -MF); ``-P`` adds an empty rule for every input but the
project file (gcc's -MP), so make does not stop when a data file has been
removed from a project.  See docs/make-example.md.

A fit keeps all of its result files older than any input until the whole
set is in place (:mod:`qfit.io.resultset`), so make refits a project whose
fit was killed while it wrote them, whichever target it checks.

``qfit deps --makefile`` prints the batch Makefile of docs/make-example.md
(installed with qfit as ``qfit/examples/Makefile``): ``qfit deps --makefile >
Makefile`` in a folder of projects.
"""

from __future__ import annotations

from pathlib import Path

from qfit.commands import options

#: the rules are the product: printed even with -q
TEXT_IS_RESULT = True

HELP = "print make rules: the project's result files depend on its project, data and model files"


def parents() -> list:
    return [options.output_dir("the folder the fit writes the results to (as for the fit)")]


def add_arguments(parser) -> None:
    parser.add_argument("project", nargs="?", help="the project file (.qfp)")
    parser.add_argument("--makefile", action="store_true",
                        help="print the example Makefile that fits every project of a folder "
                        "with make -j and refits only what changed (no project needed)")
    parser.add_argument("--depfile", metavar="FILE",
                        help="write the rules to FILE (atomically) and make FILE a target too")
    parser.add_argument("-P", "--phony", action="store_true",
                        help="add an empty rule for each data and model file (like gcc -MP)")


def make_escape(path) -> str:
    """A path as a make target or prerequisite: '$' doubled, blanks, '#', ':'
    and '\\' before them escaped."""
    text = str(path)
    text = text.replace("\\", "\\\\").replace("$", "$$").replace("#", "\\#").replace("%", "\\%")
    return text.replace(" ", "\\ ").replace("\t", "\\\t").replace(":", "\\:")


def model_file(project) -> Path | None:
    """The model file of a ``model = path/file.py:Class`` spec, as the registry resolves it."""
    spec = project.model.strip()
    if ":" not in spec:
        return None
    file_part = spec.rpartition(":")[0]
    if not file_part.endswith(".py"):
        return None
    path = Path(file_part)
    return path if path.is_absolute() else project.base_dir / path


def inputs(project) -> list[Path]:
    """The project file, then data files in project order, then the model
    file; for a joint project its file, its model file, then each
    experiment's inputs; no repeats."""
    if hasattr(project, "projects"):   # a joint project
        paths = [project.path]
        model = model_file(project.file)
        paths += [model] if model is not None else []
        for experiment in project.projects:
            paths += inputs(experiment)
        return _distinct(paths)
    paths = [project.path]
    paths += [project.resolve(row.data_file) for row in project.controls]
    paths += [project.resolve(row.data_file) for row in project.outputs]
    model = model_file(project)
    if model is not None:
        paths.append(model)
    return _distinct(paths)


def _distinct(paths) -> list[Path]:
    """``paths`` without repeats; two spellings of one path (``a/../b``
    beside ``b``, as experiments in subfolders name a shared model file)
    count once, as the first."""
    import os

    seen, out = set(), []
    for p in paths:
        key = os.path.normpath(str(p))
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def targets(project_path: Path, output_dir: str | None, project=None) -> list[Path]:
    """The result files a fit of the project writes (one .plot per
    experiment of a joint ``project``)."""
    from qfit.io.paths import result_paths

    paths = result_paths(project_path, output_dir, getattr(project, "names", ()))
    plots = [path for key, path in paths.items() if key.partition(":")[0] == "plot"]
    return [paths["m"], *plots, paths["yaml"], paths["residuals"]]


def _wrap(head: str, words: list[str]) -> str:
    lines, line = [], head
    for word in words:
        if len(line) + 1 + len(word) > 78 and line != head:
            lines.append(line + " \\")
            line = ""
        line += " " + word
    lines.append(line)
    return "\n".join(lines)


def rules(project_path, output_dir=None, depfile=None, phony=False) -> str:
    from qfit.api import load_project

    project_path = Path(project_path)
    project = load_project(project_path, check_files=False)
    goals = [make_escape(p) for p in targets(project_path, output_dir, project)]
    if depfile:
        goals.append(make_escape(depfile))
    prereqs = inputs(project)
    text = _wrap(" ".join(goals) + ":", [make_escape(p) for p in prereqs]) + "\n"
    if phony:
        text += "".join(f"\n{make_escape(p)}:\n" for p in prereqs[1:])
    return text


def example_makefile() -> str:
    """The batch Makefile shipped with qfit (docs/make-example.md)."""
    from importlib import resources

    return resources.files("qfit").joinpath("examples", "Makefile").read_text(encoding="utf-8")


def run(args, progress_factory):
    from qfit.errors import OptionError

    if args.makefile:
        if args.project or args.depfile or args.phony or args.output_dir:
            raise OptionError("--makefile takes no project and no other option")
        return 0, example_makefile().rstrip("\n")
    if not args.project:
        raise OptionError("give a project file (or --makefile for the example Makefile)")
    text = rules(args.project, args.output_dir, args.depfile, args.phony)
    if args.depfile:
        from qfit.atomic import write_text_atomic

        write_text_atomic(args.depfile, text)
        return 0, ""
    return 0, text.rstrip("\n")
