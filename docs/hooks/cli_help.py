"""A mkdocs hook: the command-line page shows every command's ``--help``, generated from the parser.

``<!-- cli-help -->`` in a page is replaced by one section per command and subcommand of
:func:`ghdbn_torch.cli.build_parser`, each with its help text as the command prints it, so the page
never falls behind the options.
"""
from __future__ import annotations

import argparse
import os

MARKER = "<!-- cli-help -->"


def _subcommands(parser: argparse.ArgumentParser):
    for action in parser._actions:  # argparse keeps its subparsers here; it has no public accessor
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def _sections(parser: argparse.ArgumentParser, prog: str) -> list[str]:
    out = []
    for name, sub in _subcommands(parser):
        path = f"{prog} {name}"
        out.append(f"### `{path}`\n\n```text\n{sub.format_help().rstrip()}\n```\n")
        out += _sections(sub, path)
    return out


def on_page_markdown(markdown, page, config, files):
    """Fill the marker with the commands' help (at a fixed width, so the page does not depend on the terminal)."""
    if MARKER not in markdown:
        return markdown
    from ghdbn_torch.cli import build_parser

    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        parser = build_parser()
        parser.prog = "ghdbn"
        text = "\n".join(_sections(parser, "ghdbn"))
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return markdown.replace(MARKER, text)
