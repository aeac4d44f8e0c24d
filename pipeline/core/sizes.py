"""Image and texture sizes as users write them (``WIDTHxHEIGHT``), and the bounds on
every count and size a command takes: beyond them a value is a typo, refused before
anything is allocated or started."""

from __future__ import annotations

#: Largest side anything here makes (a 16k texture, a 16k frame): bigger is a typo.
MAX_SIDE = 16384
#: Most time frames of one sample or shot (a frame a minute for two months: 86,400).
MAX_FRAMES = 100_000
#: Most samples per pixel of a render (Mitsuba's and Cycles' ordinary settings: 16-4096).
MAX_SPP = 65_536
#: Most instances of a scatter, workers of a cluster, iterations of a solver.
MAX_INSTANCES = 1_000_000
MAX_WORKERS = 1024
MAX_ITERATIONS = 10_000
#: Largest seed: numpy's generators take 0 .. 2^32 - 1 from a command line.
MAX_SEED = 2**32 - 1
#: Largest magnitude of a time or time code (a year of frames at 24 fps is 7.6e8): beyond
#: it the arithmetic of an effective time loses the frame, or overflows.
MAX_TIME = 1e9


def parse_size(text: str, *, max_side: int = MAX_SIDE) -> tuple[int, int]:
    """``"512x256"`` -> ``(512, 256)`` (width, height).

    Raises
    ------
    ValueError
        With the reason, when ``text`` is not two positive integers joined by
        ``x`` or a side exceeds ``max_side``.
    """
    parts = str(text).strip().lower().split("x")
    try:
        if len(parts) != 2:
            raise ValueError
        width, height = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 512x512") from None
    if width < 1 or height < 1:
        raise ValueError(f"{text!r}: width and height must be at least 1")
    if max(width, height) > max_side:
        raise ValueError(f"{text!r}: too large (at most {max_side} on a side)")
    return width, height
