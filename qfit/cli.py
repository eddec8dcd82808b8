"""Command-line front end: ``qfit [command] [options] project.qfp``.

The only module that prints or exits.  Commands: ``fit`` (the default, so
``qfit project.qfp`` fits), ``check``, ``simulate``.  Exit status: 0 success
(fit converged), 2 bad input, 3 fit not converged within the iteration
limit, 1 anything else.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from qfit import __version__

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_NOT_CONVERGED = 0, 1, 2, 3

COMMANDS = ("fit", "check", "simulate")

#: options of the fit command that take a value (needed to find the command word)
_VALUE_OPTIONS = {"-a", "-i", "-l", "-t", "-o", "--output-dir", "--write-measurements",
                  "--noise", "--seed", "--kkt-tol", "--max-iter", "--levenberg", "--tol"}

EPILOG = """\
exit status: 0 success (fit converged), 2 bad input (project, data, model or
option), 3 fit not converged within the iteration limit (results are still
written, marked not converged), 1 any other failure.

environment: QFIT_CACHE_DIR sets where the measurement-data cache is kept.
"""


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as qfit errors (exit status 2)."""

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"qfit: error: {message}\n")


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("project", help="the project file (.qfp)")
    parser.add_argument("-q", "--quiet", action="store_true", help="print only errors")
    parser.add_argument("-v", "--verbose", action="store_true", help="print more detail")
    parser.add_argument("--debug", action="store_true",
                        help="show a Python traceback on errors (for bug reports)")
    parser.add_argument("-F", "--force", action="store_true",
                        help="rebuild the measurement-data cache even if it is up to date")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="qfit", description="Estimate unknown parameters of ODE models from "
                     "measured time series.  'qfit project.qfp' fits; see the commands below.",
                     epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"qfit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="command", parser_class=_Parser)

    fit = sub.add_parser("fit", help="fit the project (the default command: 'qfit p.qfp')",
                         epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(fit)
    fit.add_argument("-R", "--residuals", action="store_true",
                     help="print the l1 and l2 residual norms per output")
    fit.add_argument("-a", "--kkt-tol", type=float, default=1e-6, metavar="TOL",
                     help="KKT tolerance: the fit converged when the scaled Gauss-Newton step "
                     "is below TOL (default 1e-6)")
    fit.add_argument("-c", "-w", "--continue", dest="continue_", action="store_true",
                     help="warm start from the previous solution (the restart file beside "
                     "the results)")
    fit.add_argument("-i", "--max-iter", type=int, default=100, metavar="N",
                     help="maximum number of Gauss-Newton iterations (default 100)")
    fit.add_argument("-l", "--levenberg", type=float, default=0.0, metavar="LAMBDA",
                     help="Levenberg-Marquardt regularisation factor (default 0)")
    fit.add_argument("-t", "--tol", type=float, default=1e-8, metavar="TOL",
                     help="integrator tolerance (default 1e-8)")
    fit.add_argument("-o", "--output-dir", metavar="DIR",
                     help="folder for the result files (default: beside the project file)")

    simulate = sub.add_parser("simulate", help="integrate with the initial values, write the "
                              ".plot file and optionally synthetic measurements",
                              epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(simulate)
    simulate.add_argument("-t", "--tol", type=float, default=1e-8, metavar="TOL",
                          help="integrator tolerance (default 1e-8)")
    simulate.add_argument("-o", "--output-dir", metavar="DIR",
                          help="folder for PROJECT.sim.plot (default: beside the project)")
    simulate.add_argument("--write-measurements", metavar="DIR",
                          help="write synthetic measurement files (named as in the outputs "
                          "block) into DIR")
    simulate.add_argument("--noise", type=float, default=0.0, metavar="REL",
                          help="Gaussian noise, standard deviation REL times the signal's "
                          "peak-to-peak range (default 0)")
    simulate.add_argument("--seed", type=int, default=0, help="random seed for the noise")

    check = sub.add_parser("check", help="parse and validate a project, load its data, "
                           "print a summary", epilog=EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    _common(check)
    return parser


def _arrange(argv: list[str]) -> list[str]:
    """Put the command word first, inserting 'fit' when none is given, so that
    'qfit -q check p.qfp' and 'qfit -a 1e-8 p.qfp' both work."""
    if not argv or argv[0] in ("-h", "--help", "--version"):
        return argv
    skip = False
    for i, word in enumerate(argv):
        if skip:
            skip = False
            continue
        if word in _VALUE_OPTIONS:
            skip = True
            continue
        if word.startswith("-"):
            continue
        if word in COMMANDS:
            return [word, *argv[:i], *argv[i + 1:]]
        break
    return ["fit", *argv]


class _StderrFormatter(logging.Formatter):
    def format(self, record):
        prefix = "qfit: warning: " if record.levelno >= logging.WARNING else "qfit: "
        return prefix + record.getMessage()


def _setup_logging(quiet: bool, verbose: bool) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_StderrFormatter())
    root = logging.getLogger("qfit")
    root.handlers[:] = [handler]
    root.propagate = False
    root.setLevel(logging.ERROR if quiet else (logging.DEBUG if verbose else logging.INFO))


class Progress:
    """Progress of long cache builds on stderr, only when it is a terminal."""

    def __init__(self, label: str, enabled: bool):
        self.label = label
        self.enabled = enabled and sys.stderr.isatty()
        self.shown = -1

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        percent = int(100 * fraction)
        if percent != self.shown:
            self.shown = percent
            end = "\n" if percent >= 100 else ""
            sys.stderr.write(f"\rqfit: reading {self.label}: {percent:3d}%{end}")
            sys.stderr.flush()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(_arrange(argv))
    if args.command is None:
        build_parser().print_help()
        return EXIT_BAD_INPUT
    _setup_logging(args.quiet, args.verbose)
    from qfit.errors import QfitError

    try:
        if args.command == "fit":
            from qfit.commands import fit

            return fit.run(args, Progress)
        from qfit.commands import check, simulate

        status, text = {"check": check.run, "simulate": simulate.run}[args.command](args, Progress)
        if not args.quiet:
            print(text)
        return status
    except QfitError as exc:
        if args.debug:
            raise
        sys.stderr.write(f"qfit: error: {exc}\n")
        return exc.exit_status
    except KeyboardInterrupt:
        sys.stderr.write("qfit: interrupted\n")
        return 130
    except Exception as exc:  # noqa: BLE001 - the last line of defence for users
        if args.debug or os.environ.get("QFIT_DEBUG"):
            raise
        sys.stderr.write(f"qfit: internal error: {type(exc).__name__}: {exc}\n"
                         f"qfit: run again with --debug for a traceback to report\n")
        return EXIT_FAILURE
