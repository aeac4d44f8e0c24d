"""Image and texture sizes as users write them: ``WIDTHxHEIGHT``."""

from __future__ import annotations

#: Largest side anything here makes (a 16k texture, a 16k frame): bigger is a typo.
MAX_SIDE = 16384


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
