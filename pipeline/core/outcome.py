"""What a ``staf`` command did, as its stage hands it to the command line to show.

Every command of :mod:`pipeline.cli` calls one function of its stage (the
``commands`` module of each stage, :mod:`pipeline.core.commands`,
:func:`pipeline.demo.demo_command`); that function does the work and returns an
:class:`Outcome` (or yields them, one as each can be shown, when it goes on after
showing something: a served page, a gallery after the demo). The stage composes the
tables and lines; the command line only prints them, so that what it shows can be
tested without a process and the stages print nothing themselves.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Outcome:
    """One thing a command shows, and its exit status.

    Attributes
    ----------
    summary
        The JSON document ``--json`` prints on stdout (``None``: nothing).
    text
        The lines printed on stdout without ``--json`` (``None``: nothing).
    messages
        Lines for stderr either way, printed before the output, each after
        ``staf: `` (``"warning: ..."``, ``"interrupted after ..."``).
    notes
        Lines for stderr without ``--json`` only (the summary carries the same
        facts), printed after the text, each after ``staf: note: ``.
    status
        The exit status of the command when this is the last thing it shows.
    """

    summary: Any = None
    text: str | None = None
    messages: tuple[str, ...] = field(default=())
    notes: tuple[str, ...] = field(default=())
    status: int = 0
