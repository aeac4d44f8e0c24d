"""Progress reporting for the ``progress(done, total)`` callbacks the stages take.

One implementation for every command: tqdm bars on stderr, silent when stderr
is not a terminal (a farm's log never fills with bar redraws).
"""

from __future__ import annotations

import sys
from collections.abc import Callable


def _on_terminal() -> bool:
    stream = sys.stderr
    return stream is not None and hasattr(stream, "isatty") and stream.isatty()


def progress_bar(desc: str, unit: str, *, unit_scale: bool = False
                 ) -> Callable[[int, int], None]:
    """A ``progress(done, total)`` callback drawing one bar; it closes at ``done >= total``.
    Without a terminal on stderr it does nothing (and tqdm is not even imported)."""
    if not _on_terminal():
        return lambda done, total: None
    state = {}

    def update(done: int, total: int) -> None:
        bar = state.get("bar")
        if bar is None:
            from tqdm import tqdm

            bar = state["bar"] = tqdm(total=total, desc=desc, unit=unit,
                                      unit_scale=unit_scale, leave=False, disable=None,
                                      file=sys.stderr)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return update


def named_progress(prefix: str, unit: str, *, unit_scale: bool = False
                   ) -> Callable[[str, int, int], None]:
    """A ``progress(name, done, total)`` callback: one bar per name (a fit's parameters)."""
    bars: dict[str, Callable[[int, int], None]] = {}

    def update(name: str, done: int, total: int) -> None:
        if name not in bars:
            bars[name] = progress_bar(f"{prefix} {name}", unit, unit_scale=unit_scale)
        bars[name](done, total)

    return update
