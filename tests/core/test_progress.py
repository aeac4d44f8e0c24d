"""Progress bars: drawn on a terminal, nothing at all in a farm's log."""

import io
import sys

from pipeline.core.progress import named_progress, progress_bar


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_bars_are_drawn_on_a_terminal_and_cleared_at_the_end(monkeypatch):
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    update = named_progress("fit", "px")
    for done in (10, 50, 100):
        update("Kd.R", done, 100)
    drawn = terminal.getvalue()
    assert "fit Kd.R" in drawn and "/100" in drawn
    assert drawn.endswith(" \r")  # closed: the line blanked (leave=False)


def test_nothing_is_written_without_a_terminal(monkeypatch):
    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    update = progress_bar("fit brdf", "frame")
    update(1, 2)
    update(2, 2)
    assert log.getvalue() == ""
