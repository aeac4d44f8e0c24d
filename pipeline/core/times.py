"""Global time of an acquisition.

The STAF model works in *normalized global time* ``t`` in [0, 1] over the
acquisition (paper section 5.2). The real start time and duration are kept so
that shot time (USD time codes) can be mapped back onto ``t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class TimeInfo:
    """Frame times of one acquisition.

    Attributes
    ----------
    times
        ``(F,)`` float64, normalized global time of each frame, in [0, 1].
        Need not be sorted; duplicates are allowed (repeated exposures).
    duration_s
        Real duration in seconds that [0, 1] spans; 0 only for synthetic
        data that has no real clock.
    start
        ISO 8601 start time of the acquisition, or ``None`` when unknown.
    """

    times: np.ndarray
    duration_s: float = 0.0
    start: str | None = None

    def __post_init__(self) -> None:
        times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        if times.size == 0:
            raise InputError("time metadata: no frames")
        bad = np.flatnonzero(~np.isfinite(times))
        if bad.size:
            raise InputError(f"time metadata: frame {bad[0]} has a non-finite time {times[bad[0]]}")
        outside = np.flatnonzero((times < -1e-9) | (times > 1 + 1e-9))
        if outside.size:
            f = outside[0]
            raise InputError(
                f"time metadata: frame {f} has normalized time {times[f]:g} outside [0, 1]"
            )
        if not np.isfinite(self.duration_s) or self.duration_s < 0:
            raise InputError(f"time metadata: invalid duration {self.duration_s!r} s")
        times.setflags(write=False)
        object.__setattr__(self, "times", times)

    @property
    def n_frames(self) -> int:
        return int(self.times.size)

    @property
    def seconds(self) -> np.ndarray:
        """``(F,)`` real seconds since the start of acquisition."""
        return self.times * self.duration_s

    @classmethod
    def from_seconds(cls, seconds, start: str | None = None) -> TimeInfo:
        """Normalize real frame times (seconds, any origin) to [0, 1].

        Raises
        ------
        InputError
            When a time is not finite or every frame has the same time.
        """
        s = np.asarray(seconds, dtype=np.float64).reshape(-1)
        if s.size == 0:
            raise InputError("time metadata: no frames")
        bad = np.flatnonzero(~np.isfinite(s))
        if bad.size:
            raise InputError(f"time metadata: frame {bad[0]} has a non-finite time {s[bad[0]]}")
        span = float(s.max() - s.min())
        if s.size > 1 and span <= 0:
            raise InputError(
                f"time metadata: all {s.size} frames share one timestamp; "
                "global time cannot be normalized"
            )
        if s.size == 1:
            return cls(np.zeros(1), 0.0, start)
        return cls((s - s.min()) / span, span, start)

    @classmethod
    def uniform(cls, n_frames: int, duration_s: float = 0.0) -> TimeInfo:
        """``n_frames`` evenly spaced over [0, 1]."""
        if n_frames < 1:
            raise InputError(f"time metadata: need at least one frame, got {n_frames}")
        return cls(np.linspace(0.0, 1.0, n_frames), duration_s)

    def to_json(self) -> dict:
        return {
            "times": [float(t) for t in self.times],
            "duration_s": float(self.duration_s),
            "start": self.start,
        }

    @classmethod
    def from_json(cls, data: dict, source: str = "times.json") -> TimeInfo:
        try:
            return cls(
                np.asarray(data["times"], dtype=np.float64),
                float(data.get("duration_s", 0.0)),
                data.get("start"),
            )
        except InputError as exc:  # consistent types, impossible values: name the file
            raise InputError(f"{source}: {str(exc).removeprefix('time metadata: ')}") \
                from None
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{source}: malformed time metadata ({exc})") from None
