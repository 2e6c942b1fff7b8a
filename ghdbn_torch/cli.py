"""The ``ghdbn`` command line.

Each concern registers its own sub-commands: a module listed in ``_COMMAND_MODULES`` defines
``register(subparsers)``, adding one or more parsers whose ``func`` attribute takes the parsed
arguments and returns an exit code. Conventions: ``--help`` everywhere, ``--seed`` for every
random choice, ``--out`` for what is written, numeric options checked by argparse with the types
below (:func:`seed`, :func:`positive_int`, :func:`float_between`, ...), and an ``--out``
checked with :func:`check_out_dir` or :func:`check_out_file` before any work starts.

The command never ends in a traceback. :func:`main` returns one of the exit codes of
:data:`EXIT_CODES` and prints one line ``ghdbn COMMAND: error: ...`` to stderr on failure:
a ``ValueError``, ``TypeError`` or ``FileNotFoundError`` is bad usage or input (exit 2, its
message alone), and so is a missing optional dependency (:class:`~ghdbn_torch._extras.MissingExtraError`,
whose message names the extra to install: ``pip install 'ghdbn-torch[vision]'``); any other exception
is a failed run (exit 1, printed as ``error: <type>:
<message>``); Ctrl-C exits 130. With the environment variable ``GHDBN_DEBUG=1`` the exception
is raised instead, traceback and all.
"""
from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import textwrap
from pathlib import Path

from . import __version__
from ._extras import MissingExtraError

__all__ = ["EXIT_CODES", "EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_USAGE", "build_parser",
           "check_out_dir", "check_out_file", "float_between", "int_between", "main", "non_negative_float",
           "non_negative_int", "positive_int", "seed"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

#: Every exit code of ``ghdbn`` and what it means (shown by ``ghdbn --help``).
EXIT_CODES = {
    EXIT_OK: "success",
    EXIT_FAILED: "the run failed: an unexpected error, printed as 'error: <type>: <message>' "
                 "(GHDBN_DEBUG=1 shows its traceback), or a system error while running (disk full, ...)",
    EXIT_USAGE: "bad usage or input: an unknown option, a value out of range, a missing or malformed input "
                "file or data set, an --out that cannot be written, an optional extra not installed",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C)",
}

# Modules that add sub-commands, in the order they appear in ``ghdbn --help``.
_COMMAND_MODULES = [
    "ghdbn_torch.experiments.cli",
    "ghdbn_torch.scenes.cli",
    "ghdbn_torch.vision.cli",
    "ghdbn_torch.imitation.cli",
    "ghdbn_torch.scale.cli",
]

_DEBUG_ENV = "GHDBN_DEBUG"
_SHORT_EPILOG = (f"Exit codes: {EXIT_OK} success, {EXIT_FAILED} failed run, {EXIT_USAGE} bad usage or input, "
                 f"{EXIT_INTERRUPTED} interrupted (see ghdbn --help).")
_MAX_MESSAGE = 1000  # characters of an error message printed


# ------------------------------------------------------------------------------------ argparse types
def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def int_between(low: int, high: int | None = None):
    """An argparse type: an integer in ``[low, high]`` (no upper bound when ``high`` is None)."""
    def parse(text: str) -> int:
        value = _integer(text)
        if value < low or (high is not None and value > high):
            want = f"an integer >= {low}" if high is None else f"an integer from {low} to {high}"
            raise argparse.ArgumentTypeError(f"expected {want}, got {text}")
        return value
    parse.__name__ = "integer"
    return parse


positive_int = int_between(1)
positive_int.__doc__ = "An argparse type: an integer >= 1."
non_negative_int = int_between(0)
non_negative_int.__doc__ = "An argparse type: an integer >= 0."
#: An argparse type for ``--seed``: an integer from 0 to 2**32 - 1 (what every generator accepts).
seed = int_between(0, 2**32 - 1)
seed.__doc__ = "An argparse type for ``--seed``: an integer from 0 to 2**32 - 1 (what every generator accepts)."


def float_between(low: float, high: float | None = None):
    """An argparse type: a finite number in ``[low, high]`` (no upper bound when ``high`` is None);
    NaN and infinities are refused."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or value < low or (high is not None and value > high):
            want = f"a finite number >= {low:g}" if high is None else f"a number from {low:g} to {high:g}"
            raise argparse.ArgumentTypeError(f"expected {want}, got {text}")
        return value
    parse.__name__ = "number"
    return parse


non_negative_float = float_between(0.0)
non_negative_float.__doc__ = "An argparse type: a finite number >= 0."


# ------------------------------------------------------------------------------------ output paths
def _nearest_existing(path: Path) -> Path:
    p = path
    while not (p.exists() or p.is_symlink()) and p != p.parent:  # a dangling link counts: it is in the way
        p = p.parent
    return p


def _writable_folder(folder: Path, option: str, path: Path) -> None:
    if not folder.is_dir():
        raise ValueError(f"{option}: cannot create {str(path)!r}: {str(folder)!r} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"{option}: cannot write to {str(path)!r}: the folder {str(folder)!r} is not writable")


def check_out_dir(path, option: str = "--out") -> Path:
    """Check that ``path`` is, or can be created as, a writable folder, without creating it.

    Raises:
        ValueError: ``path`` is an existing file, lies under a file, or cannot be written.
    """
    if str(path) == "":
        raise ValueError(f"{option}: expected a folder, got an empty path")
    path = Path(path)
    if (path.exists() or path.is_symlink()) and not path.is_dir():
        raise ValueError(f"{option}: expected a folder, but {str(path)!r} is an existing file")
    _writable_folder(_nearest_existing(path), option, path)
    return path


def check_out_file(path, option: str = "--out") -> Path:
    """Check that ``path`` can be written as a file (its folder created if need be), without writing it.

    Raises:
        ValueError: ``path`` is a folder, or its folder cannot be created or written.
    """
    if str(path) == "":
        raise ValueError(f"{option}: expected a file name, got an empty path")
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{option}: expected a file name, got the folder {str(path)!r}")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{option}: {str(path)!r} exists and is not writable")
    _writable_folder(_nearest_existing(path.parent), option, path)
    return path


# ------------------------------------------------------------------------------------ the command
def _epilog() -> str:
    lines = ["exit codes:"] + [textwrap.fill(what, 88, initial_indent=f"  {code:<5}", subsequent_indent=" " * 7)
                               for code, what in EXIT_CODES.items()]
    return "\n".join(lines) + f"\n\nSet {_DEBUG_ENV}=1 to raise errors with their traceback instead."


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every registered sub-command."""
    parser = argparse.ArgumentParser(
        prog="ghdbn",
        description="Growing Hierarchical Dynamic Bayesian Networks: learn by watching, recognise, imitate.",
        epilog=_epilog(), formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"ghdbn-torch {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:  # a concern not built yet: only its own module may be missing
            if e.name != name:
                raise
            continue
        module.register(sub)
    _add_exit_note(parser)
    return parser


def _add_exit_note(parser: argparse.ArgumentParser) -> None:
    """Give every sub-command's ``--help`` a one-line summary of the exit codes."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                if child.epilog is None:
                    child.epilog = _SHORT_EPILOG
                _add_exit_note(child)


def _one_line(text: str) -> str:
    text = " ".join(str(text).split("\n")).strip()
    return text if len(text) <= _MAX_MESSAGE else text[:_MAX_MESSAGE] + " ..."


def _debug() -> bool:
    return os.environ.get(_DEBUG_ENV, "").strip() not in ("", "0")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ghdbn`` console script; returns the process exit code (see :data:`EXIT_CODES`).

    Argument errors leave through argparse's ``SystemExit`` (code 2; ``--help`` and ``--version`` 0).
    """
    name = "ghdbn"
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help(sys.stderr)
            return EXIT_USAGE
        name = " ".join(["ghdbn", *(v for v in (args.command, getattr(args, "experiment", None)) if v)])
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if _debug():
            raise
        print(f"{name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ValueError, TypeError, FileNotFoundError, MissingExtraError) as e:
        if _debug():
            raise
        print(f"{name}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as e:  # the guard: anything else is a failed run, said in one line
        if _debug():
            raise
        message = _one_line(e)
        print(f"{name}: error: {type(e).__name__}{': ' + message if message else ''} "
              f"(set {_DEBUG_ENV}=1 for the traceback)", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
