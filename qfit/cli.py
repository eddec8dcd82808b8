"""Command-line front end: ``qfit [command] [options] project.qfp``.

The only module that prints or exits.  Commands: ``fit`` (the default, so
``qfit project.qfp`` fits), ``check``, ``simulate``, ``eig``, ``plot``,
``diff`` (two result files, no project), ``deps`` (make rules), ``init``
(a commented project file for a model), ``batch`` (many projects, in
parallel), ``multistart`` (fits from many starts), ``profile`` (profile
likelihoods).  The command
is the first word after the flags every command takes (``-q``, ``-v``,
``--debug``, ``-F``: ``qfit -q check p.qfp``); when that word is no command
name, the command is ``fit`` (``qfit -i 5 p.qfp``, ``qfit -o check p.qfp``).
Exit status: 0 success (fit converged, diff: the files agree), 2 bad input,
3 fit not converged within the iteration limit, 1 anything else (diff: the
files differ).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

from qfit import __version__
from qfit.errors import EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK

#: command name -> module in qfit.commands with HELP, parents() (the parent
#: parsers of qfit.commands.options it takes), add_arguments(parser) and
#: run(args, progress) (progress: a qfit.commands.progress.Progress)
#: returning an exit status or (status, text); optional: EPILOG (default
#: options.epilog()), TEXT_IS_RESULT = True
COMMANDS = ("fit", "check", "simulate", "plot", "diff", "deps", "eig", "init", "batch",
            "multistart", "profile")


def command_module(name: str):
    import importlib

    return importlib.import_module(f"qfit.commands.{name}")


EXIT_STATUS = """\
exit status: 0 success, 2 bad input (project, data, model or option), 1 any
other failure; a fit that does not converge within the iteration limit exits
with 3 (its results are still written, marked not converged), and diff exits
with 1 when the files differ.  'qfit COMMAND -h' shows the options of each.
"""


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as qfit errors (exit status 2)."""

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"qfit: error: {message}\n")


def build_parser(commands=COMMANDS) -> argparse.ArgumentParser:
    """The parser with the sub-parsers of ``commands`` (default: all)."""
    from qfit.commands import options

    raw = argparse.RawDescriptionHelpFormatter
    parser = _Parser(prog="qfit", description="Estimate unknown parameters of ODE models from "
                     "measured time series.  'qfit project.qfp' fits; see the commands below.",
                     epilog=f"{EXIT_STATUS}\n{options.ENVIRONMENT}", formatter_class=raw)
    parser.add_argument("--version", action="version", version=f"qfit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="command", parser_class=_Parser)
    for name in commands:
        module = command_module(name)
        command = sub.add_parser(name, parents=[options.messages(), *module.parents()],
                                 help=module.HELP, description=module.HELP,
                                 epilog=getattr(module, "EPILOG", None) or options.epilog(),
                                 formatter_class=raw)
        module.add_arguments(command)
    return parser


def _first_word(argv: list[str]) -> int:
    """Index of the first word that is none of the leading flags (module doc);
    ``-qv`` is two of them.  Any other option may take a value, which is not
    a command word even if it is spelt like one (``-o check``)."""
    from qfit.commands.options import LEADING_FLAGS

    def leading(word):
        return word in LEADING_FLAGS or (
            len(word) > 2 and word[0] == "-" and word[1] != "-"
            and all(f"-{c}" in LEADING_FLAGS for c in word[1:]))

    i = 0
    while i < len(argv) and leading(argv[i]):
        i += 1
    return i


def with_command(argv: list[str]) -> list[str]:
    """``argv`` with the command word first, ``fit`` when there is none."""
    i = _first_word(argv)
    if i < len(argv) and argv[i] in COMMANDS:
        return [argv[i], *argv[:i], *argv[i + 1:]]
    return ["fit", *argv]


def unknown_command(argv: list[str]) -> str | None:
    """The message for a command word that looks misspelt ('qfit chek p.qfp'):
    close to a command name, no file, and no path or file name suffix (a
    project file that does not exist is reported as such); or for one that
    stands after an option with a value (:func:`_misplaced_command`)."""
    i = _first_word(argv)
    if i == len(argv):
        return None
    word = argv[i]
    if word.startswith("-") and word != "--":
        return _misplaced_command(argv, i)
    if word in COMMANDS or "." in word or "/" in word or os.sep in word:
        return None
    import difflib

    close = difflib.get_close_matches(word, COMMANDS, n=1)
    if not close or os.path.exists(word):
        return None
    return (f"unknown command '{word}' (did you mean '{close[0]}'?); the commands are "
            f"{', '.join(COMMANDS)}")


def _misplaced_command(argv: list[str], first_option: int) -> str | None:
    """The message for a command word after an option that takes a value
    ('qfit -t 1e-6 simulate p.qfp'), which would otherwise fit and complain
    about 'unrecognized arguments'.  A command name right after an option is
    that option's value ('qfit -o check p.qfp' fits into the folder check)."""
    for j in range(first_option + 2, len(argv)):
        word, before = argv[j], argv[j - 1]
        if before == "--":
            return None
        if word in COMMANDS and not before.startswith("-") and not os.path.exists(word):
            moved = [word, *argv[:j], *argv[j + 1:]]
            return (f"options other than -q, -v, --debug and -F go after the command word: "
                    f"qfit {' '.join(moved)}")
    return None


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


class _ReaderMayLeave:
    """A console stream that outlives its reader: after a broken pipe
    (``qfit p.qfp | head -1``) everything more goes to the null device, so the
    work goes on, every result file is written and the exit status is the
    one the work earned."""

    def __init__(self, stream):
        self._stream = stream
        self.reader_left = False

    def write(self, text):
        if not self.reader_left:
            try:
                return self._stream.write(text)
            except (OSError, ValueError):  # EPIPE, EBADF, a closed file
                self._leave()
        return len(text)

    def flush(self):
        if not self.reader_left:
            try:
                self._stream.flush()
            except (OSError, ValueError):
                self._leave()

    def _leave(self):
        self.reader_left = True
        try:  # the interpreter flushes the stream's buffer at exit: let it reach nothing
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self._stream.fileno())
            os.close(devnull)
        except (OSError, ValueError, AttributeError):  # no file descriptor (a test's capture)
            pass

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _console(stream):
    """``stream`` made safe to write to: a stream Python could not open (the
    file descriptor was closed when qfit started, ``qfit p.qfp >&-``) is None
    and becomes the null device."""
    if stream is None:
        stream = open(os.devnull, "w", encoding="utf-8")
    return _ReaderMayLeave(stream)


def main(argv: list[str] | None = None) -> int:
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _console(sys.stdout), _console(sys.stderr)
    try:
        return _main(argv)
    finally:
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        sys.stdout, sys.stderr = streams


def _main(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv == ["--version"]:  # answered before any command module is imported
        print(f"qfit {__version__}")
        return EXIT_OK
    if not argv or argv[0] in ("-h", "--help", "--version"):
        parser = build_parser()
        args = parser.parse_args(argv)
    else:
        message = unknown_command(argv)
        if message:
            sys.stderr.write(f"qfit: error: {message}\n")
            return EXIT_BAD_INPUT
        argv = with_command(argv)
        # only the command's parser: importing and building all seven takes about 4 ms
        parser = build_parser(argv[:1])
        args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    _setup_logging(args.quiet, args.verbose)
    from qfit.errors import QfitError
    from qfit.commands.progress import Progress

    progress = Progress(enabled=not args.quiet)
    try:
        module = command_module(args.command)
        outcome = _run_command(module, args, progress)
        progress.finish()
        if isinstance(outcome, tuple):
            status, text = outcome
            # -q silences messages, not a command's product (deps prints rules)
            if text and (not args.quiet or getattr(module, "TEXT_IS_RESULT", False)):
                print(text)
            return status
        return outcome
    except QfitError as exc:
        progress.end()
        if args.debug:
            raise
        sys.stderr.write(f"qfit: error: {exc}\n")
        return exc.exit_status
    except KeyboardInterrupt:
        progress.end()
        sys.stderr.write("qfit: interrupted\n")
        return 130
    except Exception as exc:  # noqa: BLE001 - the last line of defence for users
        progress.end()
        if args.debug or os.environ.get("QFIT_DEBUG"):
            raise
        if isinstance(exc, OSError) and exc.filename is not None:
            # a path the user gave cannot be written or read (a file where a
            # folder should be, permissions, a full disk): their input, exit 2
            sys.stderr.write(f"qfit: error: {exc.filename}: {exc.strerror or exc}\n")
            return EXIT_BAD_INPUT
        culprit = user_code_frame(exc)
        if culprit is not None:
            # the user's model raised: their code, their input (exit 2), and the
            # place to look is their line, not qfit's internals
            sys.stderr.write(f"qfit: error: the model code raised {type(exc).__name__}: {exc}\n"
                             f"  {culprit.filename}:{culprit.lineno} in {culprit.name}: "
                             f"{(culprit.line or '').strip()}\n")
            return EXIT_BAD_INPUT
        sys.stderr.write(f"qfit: internal error: {type(exc).__name__}: {exc}\n"
                         f"qfit: run again with --debug for a traceback to report\n")
        return EXIT_FAILURE


#: the commands that evaluate the model: numpy's floating-point warnings of
#: model code become one qfit warning per source line, the others are silent
#: (qfit.integrate.model_warnings)
MODEL_COMMANDS = ("fit", "check", "simulate", "eig", "multistart", "profile")


def _run_command(module, args, progress):
    if args.command not in MODEL_COMMANDS:
        return module.run(args, progress)
    from qfit.integrate.model_warnings import watch_model_warnings

    with watch_model_warnings(fresh=True):
        return module.run(args, progress)


def user_code_frame(exc: BaseException):
    """The innermost traceback frame in code that is neither qfit's, the
    standard library's nor an installed package's: a model file the project
    names (None if the exception did not pass through one)."""
    import sysconfig
    import traceback
    from pathlib import Path

    import qfit

    ours = str(Path(qfit.__file__).resolve().parent)
    libraries = {str(Path(sysconfig.get_paths()[key]).resolve())
                 for key in ("stdlib", "platstdlib", "purelib", "platlib")}
    for frame in reversed(traceback.extract_tb(exc.__traceback__)):
        where = str(Path(frame.filename).resolve())
        if frame.filename.startswith("<") or where.startswith(ours):
            continue
        if any(where.startswith(folder) for folder in libraries):
            continue
        return frame
    return None
