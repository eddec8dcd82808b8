"""The options several commands take, each defined once as an argparse parent
parser (``add_parser(name, parents=...)``), and the texts under a command's
help.

A command module lists the parents it takes in ``parents()`` and adds its own
options in ``add_arguments(parser)``; :mod:`qfit.cli` adds :func:`messages`
to every command.  The parents are made by factories because the ``-o`` help
names what each command writes there.
"""

from __future__ import annotations

import argparse

#: the flags of :func:`messages` and :func:`force`; they take no value, so
#: they may stand before the command word ('qfit -q check p.qfp')
QUIET, VERBOSE, DEBUG, FORCE = ("-q", "--quiet"), ("-v", "--verbose"), ("--debug",), ("-F", "--force")
LEADING_FLAGS = frozenset((*QUIET, *VERBOSE, *DEBUG, *FORCE))

# The texts are wrapped here: the help keeps them as they are (argparse's
# RawDescriptionHelpFormatter), so that paragraphs stay apart.
ENVIRONMENT = """\
environment: QFIT_CACHE_DIR sets where the measurement-data cache and the
built project parser are kept; QFIT_PROGRESS_AFTER (seconds, default 0.5)
how long a phase of the work runs before stderr shows it.
"""

#: the exit statuses of a command that reads a project and writes or prints
#: what it found (the fit and diff have their own)
EXIT_STATUS = """\
exit status: 0 success, 2 bad input (project, data, model or option), 1 any
other failure.
"""


def epilog(exit_status: str = EXIT_STATUS) -> str:
    """The text under the help of a command that reads a project."""
    return f"{exit_status}\n{ENVIRONMENT}"


def _parent() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(add_help=False)


def messages() -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument(*QUIET, action="store_true", help="print only errors")
    parent.add_argument(*VERBOSE, action="store_true", help="print more detail")
    parent.add_argument(*DEBUG, action="store_true",
                        help="show a Python traceback on errors (for bug reports)")
    return parent


def project() -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument("project", help="the project file (.qfp)")
    return parent


def force() -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument(*FORCE, action="store_true",
                        help="rebuild the measurement-data cache even if it is up to date")
    return parent


def folder_name(text: str) -> str:
    """An -o argument: a folder name, never empty (which would silently mean
    'beside the project')."""
    if not text.strip():
        raise argparse.ArgumentTypeError("the folder name is empty")
    return text


def output_dir(help: str) -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument("-o", "--output-dir", metavar="DIR", type=folder_name, help=help)
    return parent


#: the integrator tolerances -t accepts: below 1e-14 the steps drown in rounding
#: (the run would only end at its step limit), above 1e-2 the error control is void
TOL_RANGE = (1e-14, 1e-2)


def integrator_tol() -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument("-t", "--tol", type=float, default=1e-8, metavar="TOL",
                        help=f"integrator tolerance, {TOL_RANGE[0]:g} to {TOL_RANGE[1]:g} "
                        "(default 1e-8)")
    return parent


#: the values of --integrator (qfit.integrate.solve.METHODS; the numerics are not imported here)
INTEGRATORS = ("rkf45", "rodas", "auto")


def integrator_choice() -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument("--integrator", choices=INTEGRATORS, default=None,
                        help="the stepper: rkf45 (explicit), rodas (linearly implicit, for "
                        "stiff models and algebraic states) or auto (rodas where a stiffness "
                        "test says so); default: the project's 'integrator' key, else rkf45")
    return parent


def check_integrator_tol(tol: float) -> None:
    from qfit.errors import OptionError

    low, high = TOL_RANGE
    if not low <= tol <= high:
        raise OptionError(f"-t (integrator tolerance) must lie in [{low:g}, {high:g}], "
                          f"got {tol:g}")


def worker_count(text: str) -> int:
    """A -j argument: a whole number of worker processes, at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def parallel() -> argparse.ArgumentParser:
    """-j N | --scheduler ADDRESS: where the independent tasks (fits) run
    (:func:`qfit.parallel.executor`)."""
    parent = _parent()
    where = parent.add_mutually_exclusive_group()
    where.add_argument("-j", "--jobs", type=worker_count, default=None, metavar="N",
                       help="run the tasks in N local worker processes (default: one per "
                       "core; 1: one after the other in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run the tasks on the Dask distributed cluster whose scheduler "
                       "is at ADDRESS (tcp://host:port; needs pip install 'qfit[dask]'); the "
                       "project's files travel with the tasks, no shared file system is needed")
    return parent
