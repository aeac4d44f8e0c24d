"""Reading a capture folder (the boundary between capture and the fits).

Layout (``docs/formats.md``)::

    capture.json                 manifest: plan, dome, cameras, controller, units
    calibration.json             written by ``staf calibrate`` (geometry)
    calibration/wand/            camNN.exr: channel posPPP, wand spot radiance
    calibration/mirror_ball/     camNN.exr: channel ledLLL, highlight radiance
    calibration/white/           camNN.exr: ledLLL.R/.G/.B, white standard radiance
    frames/FFFF/                 camNN.exr: ledLLL.R/.G/.B, sample radiance
    */unit.json                  each unit's entry: times, images, faults, controller log

Every image is linear HDR radiance (half float) in the camera's raw units;
NaN marks pixels without a usable exposure (saturated in all of them).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .exr import read_exr
from .folders import read_header, read_json_object
from .geometry import PinholeCamera

FORMAT = "staf-capture"
VERSION = 1
MANIFEST = "capture.json"
UNIT_ENTRY = "unit.json"
CALIBRATION = "calibration.json"
CHANNELS = ("R", "G", "B")


def frame_unit(index: int) -> str:
    return f"frames/{index:04d}"


def camera_file(camera: int) -> str:
    return f"cam{camera:02d}.exr"


def led_channel(led: int) -> str:
    return f"led{led:03d}"


class CaptureFolder:
    """A capture folder opened for reading.

    Attributes
    ----------
    path, manifest
        The folder and its parsed ``capture.json``.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"{self.path}: no such capture folder")
        self.manifest = read_header(self.path / MANIFEST, FORMAT, VERSION, "capture")
        for key in ("plan", "cameras", "units"):
            if key not in self.manifest:
                raise InputError(f"{self.path / MANIFEST}: missing key {key!r}")

    @property
    def plan(self) -> dict:
        return self.manifest["plan"]

    @property
    def camera_indices(self) -> list[int]:
        return [int(c["index"]) for c in self.manifest["cameras"]]

    def nominal_cameras(self) -> list[PinholeCamera]:
        """The design's cameras, in the order of :attr:`camera_indices`."""
        return [PinholeCamera.from_dict(c.get("nominal", {}),
                                        f"{self.path / MANIFEST}: camera {c.get('index')}")
                for c in self.manifest["cameras"]]

    def unit(self, name: str) -> dict:
        """The entry of a complete unit; :class:`InputError` when it is missing."""
        entry = self.path / name / UNIT_ENTRY
        if not entry.is_file():
            raise InputError(f"{self.path}: unit {name} is missing or incomplete")
        return read_json_object(entry)

    def frames(self) -> list[str]:
        """Names of the complete frame units, in time order."""
        return [u["unit"] for u in self.manifest["units"] if u["unit"].startswith("frames/")]

    def images(self, unit: str, camera: int) -> dict[str, np.ndarray]:
        """Every channel of one camera's image of ``unit`` (empty if it has none)."""
        file = self.path / unit / camera_file(camera)
        if not file.is_file():
            self.unit(unit)  # a missing unit is an error; a missing camera is not
            return {}
        return read_exr(file)
