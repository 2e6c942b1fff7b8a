"""The ``ghdbn`` command line.

Each concern registers its own sub-commands: a module listed in ``_COMMAND_MODULES`` defines
``register(subparsers)``, adding one or more parsers whose ``func`` attribute takes the parsed
arguments and returns an exit code. Conventions: ``--help`` everywhere, ``--seed`` for every
random choice, ``--out`` for what is written; errors go to stderr with exit code 2 (bad usage or
input) or 1 (a failure while running).
"""
from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__

# Modules that add sub-commands, in the order they appear in ``ghdbn --help``.
_COMMAND_MODULES = [
    "ghdbn_torch.experiments.cli",
    "ghdbn_torch.scenes.cli",
    "ghdbn_torch.vision.cli",
    "ghdbn_torch.imitation.cli",
]


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every registered sub-command."""
    parser = argparse.ArgumentParser(
        prog="ghdbn",
        description="Growing Hierarchical Dynamic Bayesian Networks: learn by watching, recognise, imitate.",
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
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``ghdbn`` console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, FileNotFoundError) as e:
        print(f"ghdbn {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
