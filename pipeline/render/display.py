"""A headless X display for GL renders (Xvfb + Mesa llvmpipe), shared by every GL renderer.

:func:`virtual_display` starts one Xvfb server for the process and sets
``DISPLAY`` inside the block. Nothing about texture sampling is changed:
the renderers run with the driver's ordinary filtering (mip-maps,
anisotropy), as a user's would.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import time

from ..core import interrupts
from ..core.errors import StafError

_XVFB: dict = {}  # the process's Xvfb: {"proc": Popen, "display": ":N"}


def start_xvfb() -> str:
    """The display of this process's Xvfb server, started on first use (``":N"``).

    Raises
    ------
    StafError
        When Xvfb is not installed or does not start.
    """
    proc = _XVFB.get("proc")
    if proc is not None and proc.poll() is None:
        return _XVFB["display"]
    if shutil.which("Xvfb") is None:
        raise StafError("Xvfb is not installed (Debian: xvfb; set-up installs it as root)")
    for number in range(90, 190):
        if os.path.exists(f"/tmp/.X11-unix/X{number}") or os.path.exists(f"/tmp/.X{number}-lock"):
            continue
        proc = subprocess.Popen(["Xvfb", f":{number}", "-screen", "0", "1024x768x24",
                                 "-nolisten", "tcp"], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        for _ in range(200):
            if os.path.exists(f"/tmp/.X11-unix/X{number}") or proc.poll() is not None:
                break
            time.sleep(0.02)
        if proc.poll() is None:
            break
    else:
        raise StafError("could not start Xvfb on any display :90-:189")
    _XVFB.update(proc=proc, display=f":{number}")
    interrupts.at_exit(_stop_xvfb)
    return _XVFB["display"]


def _stop_xvfb() -> None:
    proc = _XVFB.pop("proc", None)
    if proc is not None and proc.poll() is None:
        proc.terminate()
        proc.wait(timeout=10)


@contextlib.contextmanager
def virtual_display():
    """An Xvfb display for this process (``DISPLAY`` set inside the block).

    One server serves the whole process and stops when it exits: MaterialX's
    GL context keeps its X connection for the process's lifetime, so a second
    server on the same display number would break the next renderer.

    Raises
    ------
    StafError
        When Xvfb is not installed or does not start.
    """
    old = os.environ.get("DISPLAY")
    display = start_xvfb()
    os.environ["DISPLAY"] = display
    try:
        yield display
    finally:
        if old is None:
            os.environ.pop("DISPLAY", None)
        else:
            os.environ["DISPLAY"] = old
