"""Command-line front end: ``qfit [command] [options] project.qfp``.

The only module that prints or exits.  Commands: ``fit`` (the default, so
``qfit project.qfp`` fits), ``check``, ``simulate``, ``plot``, ``diff``
(two result files, no project), ``deps`` (make rules).  Exit status: 0 success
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

#: command name -> module in qfit.commands with HELP, add_arguments(parser)
#: and run(args, progress_factory) returning an exit status or (status, text);
#: optional module flags: TAKES_PROJECT = False, TEXT_IS_RESULT = True
COMMANDS = ("fit", "check", "simulate", "plot", "diff", "deps", "eig")


def command_module(name: str):
    import importlib

    return importlib.import_module(f"qfit.commands.{name}")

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


def _common(parser: argparse.ArgumentParser, takes_project: bool = True) -> None:
    if takes_project:  # a command module may declare TAKES_PROJECT = False (diff)
        parser.add_argument("project", help="the project file (.qfp)")
    parser.add_argument("-q", "--quiet", action="store_true", help="print only errors")
    parser.add_argument("-v", "--verbose", action="store_true", help="print more detail")
    parser.add_argument("--debug", action="store_true",
                        help="show a Python traceback on errors (for bug reports)")
    parser.add_argument("-F", "--force", action="store_true",
                        help="rebuild the measurement-data cache even if it is up to date")


def build_parser(commands=COMMANDS) -> argparse.ArgumentParser:
    """The parser with the sub-parsers of ``commands`` (default: all)."""
    parser = _Parser(prog="qfit", description="Estimate unknown parameters of ODE models from "
                     "measured time series.  'qfit project.qfp' fits; see the commands below.",
                     epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"qfit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="command", parser_class=_Parser)

    for name in commands:
        module = command_module(name)
        command = sub.add_parser(name, help=module.HELP, description=module.HELP, epilog=EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
        _common(command, getattr(module, "TAKES_PROJECT", True))
        module.add_arguments(command)
    return parser


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """Option strings of all commands that take a value."""
    options = set()
    for action in parser._subparsers._group_actions[0].choices.values():
        for sub_action in action._actions:
            if sub_action.option_strings and sub_action.nargs != 0:
                options.update(sub_action.option_strings)
    return options


def _arrange(argv: list[str], parser: argparse.ArgumentParser) -> list[str]:
    """Put the command word first, inserting 'fit' when none is given, so that
    'qfit -q check p.qfp' and 'qfit -a 1e-8 p.qfp' both work."""
    if not argv or argv[0] in ("-h", "--help", "--version"):
        return argv
    value_options = _value_options(parser)
    skip = False
    for i, word in enumerate(argv):
        if skip:
            skip = False
            continue
        if word in value_options:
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
    if argv == ["--version"]:  # answered before any command module is imported
        print(f"qfit {__version__}")
        return EXIT_OK
    if argv and not argv[0].startswith("-"):
        # 'qfit check p.qfp' or 'qfit p.qfp': the command is known without
        # the option tables of the others, so only its parser is built
        # (importing and building all seven takes about 4 ms)
        command = argv[0] if argv[0] in COMMANDS else "fit"
        parser = build_parser((command,))
        args = parser.parse_args(argv if argv[0] in COMMANDS else ["fit", *argv])
    else:
        parser = build_parser()
        args = parser.parse_args(_arrange(argv, parser))
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    _setup_logging(args.quiet, args.verbose)
    from qfit.errors import QfitError

    try:
        module = command_module(args.command)
        outcome = module.run(args, Progress)
        if isinstance(outcome, tuple):
            status, text = outcome
            # -q silences messages, not a command's product (deps prints rules)
            if text and (not args.quiet or getattr(module, "TEXT_IS_RESULT", False)):
                print(text)
            return status
        return outcome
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
        if isinstance(exc, OSError) and exc.filename is not None:
            # a path the user gave cannot be written or read (a file where a
            # folder should be, permissions, a full disk): their input, exit 2
            sys.stderr.write(f"qfit: error: {exc.filename}: {exc.strerror or exc}\n")
            return EXIT_BAD_INPUT
        sys.stderr.write(f"qfit: internal error: {type(exc).__name__}: {exc}\n"
                         f"qfit: run again with --debug for a traceback to report\n")
        return EXIT_FAILURE
