"""Clocks of a time-lapse session: the wall clock, or a simulated one.

The session schedules frames on a :class:`SessionClock`. Against hardware it
is the :class:`WallClock` (frames wait for real time). A simulated sample
evolves on a :class:`SimulatedClock`, which jumps to the next frame instead
of waiting and otherwise stands still: the sample does not change while a
frame is captured, and a frame's content depends only on its scheduled time,
which makes simulated sessions reproducible (and resumable byte for byte).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod


class SessionClock(ABC):
    """Seconds since the epoch, and a way to wait for a moment."""

    @abstractmethod
    def now(self) -> float:
        """Current time, seconds since the epoch."""

    @abstractmethod
    def sleep_until(self, moment: float) -> None:
        """Return at ``moment`` (at once if it has passed)."""


class WallClock(SessionClock):
    """Real time."""

    def now(self) -> float:
        return time.time()

    def sleep_until(self, moment: float) -> None:
        while (left := moment - time.time()) > 0:
            time.sleep(min(left, 1.0))


class SimulatedClock(SessionClock):
    """A clock that moves only when waited on.

    Parameters
    ----------
    start
        Its time at creation, seconds since the epoch.
    """

    def __init__(self, start: float):
        self._now = float(start)

    def now(self) -> float:
        return self._now

    def sleep_until(self, moment: float) -> None:
        self._now = max(self._now, float(moment))
