"""The editing stage's ``staf`` command: ``edit EDIT``.

Called by :mod:`pipeline.cli.edit` with the parsed options; returns the
:class:`~pipeline.core.outcome.Outcome` the command line shows. Light to import: the
edits (numpy, scipy, OpenUSD) load inside.
"""

from __future__ import annotations

import os

from ..core.outcome import Outcome


def edit_command(edit: str, source: str | os.PathLike, out: str | os.PathLike, *,
                 options: dict, overwrite: bool = False) -> Outcome:
    """``staf edit EDIT``: :func:`pipeline.edit.run.run_edit` with ``options`` (the
    fields of :class:`~pipeline.edit.run.EditOptions` given).

    Returns
    -------
    Outcome
        The edit's report and the line naming what was written.
    """
    from .run import EditOptions, run_edit

    report = run_edit(edit, source, out, EditOptions(**options), overwrite=overwrite)
    return Outcome(report, f"staf edit {edit}: wrote {out}")
