"""The command reference, ``docs/commands.md``, generated from the parsers.

``python -m pipeline.cli.reference`` rewrites the page; ``tests/test_cli_reference.py``
fails when the page is not what the parsers say, so the reference cannot fall behind
the command line.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path

#: The page, in a checkout (docs/ is not installed with the package).
PAGE = Path(__file__).resolve().parents[2] / "docs" / "commands.md"
#: Help is wrapped at this width whatever the terminal, so the page is the same
#: everywhere.
WIDTH = 90


def subcommands(parser: argparse.ArgumentParser,
                path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...],
                                                             argparse.ArgumentParser]]:
    """Every command under ``parser``, depth first in the order they were added: its
    words (``("fit", "staf")``) and its parser. Groups (``staf fit``) come before their
    commands; aliases are left out."""
    for action in parser._actions:  # argparse offers no public walk of its sub-parsers
        if isinstance(action, argparse._SubParsersAction):
            seen = set()
            for name, sub in action.choices.items():
                if id(sub) in seen:
                    continue
                seen.add(id(sub))
                yield (*path, name), sub
                yield from subcommands(sub, (*path, name))


@contextlib.contextmanager
def _columns(width: int):
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width + 2)  # argparse wraps at COLUMNS - 2
    try:
        yield
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def command_reference(parser: argparse.ArgumentParser | None = None) -> str:
    """The Markdown page: every command's ``--help``, as ``staf`` prints it."""
    if parser is None:
        from . import build_parser

        parser = build_parser()
    with _columns(WIDTH):
        sections = [("staf", parser.format_help())]
        sections += [("staf " + " ".join(words), sub.format_help())
                     for words, sub in subcommands(parser)]
    lines = ["# Command reference", "",
             "Every `staf` command's `--help`, generated from the parsers by `python -m",
             "pipeline.cli.reference` (`tests/test_cli_reference.py` checks that it is",
             "current). What the commands are for, with examples, is in the",
             "[user guide](user-guide.md); exit statuses and the conventions every command",
             "follows are in its [command line](user-guide.md#the-command-line) section.", ""]
    lines += [f"- [`{name}`](#{_anchor(name)})" for name, _ in sections[1:]]
    for name, text in sections:
        lines += ["", f"## {name}", "", "```text", text.rstrip("\n"), "```"]
    return "\n".join(lines) + "\n"


def _anchor(title: str) -> str:
    """GitHub's anchor of a heading: lower case, spaces to hyphens, punctuation gone."""
    return "".join(c for c in title.lower().replace(" ", "-") if c.isalnum() or c in "-_")


def main() -> int:
    PAGE.write_text(command_reference())
    print(PAGE)
    return 0


if __name__ == "__main__":
    sys.exit(main())
