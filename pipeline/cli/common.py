"""What every command module of :mod:`pipeline.cli` shares: the parser class, the
argument types (each bound named when a value is refused), the common options, and
:func:`show`, which prints what a stage's command function returns."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys

from ..core import sizes as S
from ..core.outcome import Outcome


def show(args: argparse.Namespace, result) -> int:
    """Print a command's :class:`~pipeline.core.outcome.Outcome` (or each one an iterable
    of them yields, as it comes: a page's address before serving it); returns the exit
    status of the last.

    Its messages go to stderr first, then the JSON summary (``--json``) or the text to
    stdout, then (text only) its notes to stderr; stdout is flushed after each, so a
    pipe sees what was shown before the command goes on.
    """
    status = 0
    for outcome in (result,) if isinstance(result, Outcome) else result:
        for line in outcome.messages:
            print(f"staf: {line}", file=sys.stderr)
        if getattr(args, "json", False):
            if outcome.summary is not None:
                print(json.dumps(outcome.summary, indent=2, default=str), flush=True)
        else:
            if outcome.text is not None:
                print(outcome.text, flush=True)
            for note in outcome.notes:
                print(f"staf: note: {note}", file=sys.stderr)
        status = outcome.status
    return status


def parameter_list(text: str | None) -> tuple[str, ...] | None:
    """``--parameters LIST``: the comma-separated names (None: not given)."""
    return tuple(p.strip() for p in text.split(",") if p.strip()) if text else None


def size(text: str) -> tuple[int, int]:
    """An argparse type: ``WIDTHxHEIGHT`` (:func:`pipeline.core.sizes.parse_size`)."""
    try:
        return S.parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def times(text: str) -> tuple[float, ...]:
    """An argparse type: comma-separated finite global times (``0,0.5,1``)."""
    try:
        values = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected times like 0,0.5,1") from None
    if not values or not all(math.isfinite(t) for t in values):
        raise argparse.ArgumentTypeError(f"{text!r}: expected finite times like 0,0.5,1")
    return values


def int_in(low: int, high: int):
    """An argparse type: an integer in ``low..high`` (the bound named when refused)."""

    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is outside {low}..{high}")
        return value

    return integer


def real_in(low: float, high: float, *, open_low: bool = False):
    """An argparse type: a finite number in ``low..high`` (above ``low`` when
    ``open_low``), the bound named when refused."""

    def number(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if not (low < value if open_low else low <= value) or value > high:
            side = "above" if open_low else "from"
            raise argparse.ArgumentTypeError(f"{value:g} is outside the range ({side} {low:g} "
                                             f"to {high:g})")
        return value

    return number


#: A negative number is a value, not an option: ``--time -1e3``, ``--offset -.5``, ``-inf``
#: (argparse's own test knows ``-1`` and ``-.5`` only, and took ``-1e3`` for an option).
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$",
                             re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """Usage errors as one line, like every other error (``--help`` shows the usage);
    no abbreviated options (``--frame`` is not ``--frames``); negative numbers as
    values."""

    def __init__(self, *args, **kwargs):
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def common(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``--json`` and ``--overwrite``, as most commands take them; returns ``p``."""
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing outputs (atomically)")
    return p


def json_option(p: argparse.ArgumentParser) -> None:
    """``--json`` alone, for the commands that replace nothing."""
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def add_cluster_options(p: argparse.ArgumentParser, what: str = "run") -> None:
    """``--scheduler ADDRESS`` or ``--workers N``: where the command's tasks run."""
    group = p.add_mutually_exclusive_group()
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help=f"{what} on this Dask cluster (e.g. tcp://host:8786)")
    group.add_argument("--workers", type=int_in(1, S.MAX_WORKERS), metavar="N",
                       help=f"{what} on a local Dask cluster of N worker processes")
