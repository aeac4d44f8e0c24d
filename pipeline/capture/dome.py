"""Geometry of the light/camera dome (paper section 4.1).

The skeleton is an icosahedron of radius ``radius_m`` centred on the sample,
one vertex at the zenith (z up, the sample's normal). Lights: 5 LEDs evenly
spaced along each of its 30 struts (at 1/6 ... 5/6 of the strut), 150 in all,
80 of them at or above the sample's plane (10 exactly on it). Cameras: the 16 hubs above the sample
of the frequency-2 geodesic subdivision of that icosahedron - the zenith, the
5 upper vertices, and the midpoints of the 10 struts between them, pushed out
to the sphere. (An icosahedron has only 6 vertices above the plane; the
paper's 16 cameras "on the icosahedron vertices" fit these 16 hubs exactly.)
The middle LED of such a strut sits just inside the camera on its hub.

A dome description file (TOML or JSON, see :meth:`DomeGeometry.read`) lists
every LED and camera position explicitly, so a studio can describe its own
dome; :func:`default_dome` reproduces the paper's.
"""

from __future__ import annotations

import json
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.folders import write_text_atomic
from ..core.geometry import PinholeCamera

LEDS_PER_STRUT = 5

#: The calibration wand's positioning stage: one standard deviation of where it puts
#: the wand about where it was sent (metres), as a stage's data sheet states it.
STAGE_REPEATABILITY_M = 2e-5


def stage_repeatability(value, where: str) -> float:
    """``value`` as a wand stage's repeatability (metres); an InputError naming ``where``
    unless it is a positive, finite number."""
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not 0 < value < float("inf"):
        raise InputError(f"{where} must be a positive number of metres, got {value!r}")
    return float(value)


def icosahedron(radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and edges of an icosahedron with one vertex at +z.

    Returns
    -------
    vertices : ``(12, 3)`` float64 on the sphere of ``radius``; vertex 0 is the
        zenith, 1-5 the upper ring, 6-10 the lower ring, 11 the nadir.
    edges : ``(30, 2)`` int vertex index pairs.
    """
    ring_z = 1.0 / np.sqrt(5.0)
    ring_r = 2.0 / np.sqrt(5.0)
    k = np.arange(5)
    upper = np.stack([ring_r * np.cos(2 * np.pi * k / 5), ring_r * np.sin(2 * np.pi * k / 5),
                      np.full(5, ring_z)], axis=1)
    lower = np.stack([ring_r * np.cos(2 * np.pi * (k + 0.5) / 5),
                      ring_r * np.sin(2 * np.pi * (k + 0.5) / 5), np.full(5, -ring_z)], axis=1)
    vertices = np.concatenate([[[0, 0, 1]], upper, lower, [[0, 0, -1]]]) * radius
    # Edges: the shortest vertex distances (all 30 have the same length).
    d = np.linalg.norm(vertices[:, None] - vertices[None], axis=-1)
    edge_length = np.min(d[d > 1e-9])
    i, j = np.nonzero(np.triu(np.abs(d - edge_length) < 1e-6 * radius, 1))
    return vertices, np.stack([i, j], axis=1)


@dataclass(frozen=True)
class DomeGeometry:
    """Positions of lights and cameras in the dome frame (metres, z up, sample at 0).

    Attributes
    ----------
    leds : ``(L, 3)`` float64 LED positions.
    cameras : ``(C, 3)`` float64 camera centres.
    radius_m : nominal dome radius.
    """

    leds: np.ndarray
    cameras: np.ndarray
    radius_m: float

    def __post_init__(self) -> None:
        for name in ("leds", "cameras"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
                raise InputError(f"dome geometry: {name} must be a non-empty (N, 3) list, "
                                 f"got shape {arr.shape}")
            if not np.isfinite(arr).all():
                raise InputError(f"dome geometry: non-finite {name} position")
            near = np.flatnonzero(np.linalg.norm(arr, axis=1) < 1e-6)
            if near.size:
                raise InputError(f"dome geometry: {name[:-1]} {near[0]} sits on the sample")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not self.radius_m > 0:
            raise InputError(f"dome geometry: radius must be positive, got {self.radius_m}")

    @property
    def light_directions(self) -> np.ndarray:
        """``(L, 3)`` unit vectors from the sample centre to each LED."""
        return self.leds / np.linalg.norm(self.leds, axis=1, keepdims=True)

    @property
    def view_directions(self) -> np.ndarray:
        """``(C, 3)`` unit vectors from the sample centre to each camera."""
        return self.cameras / np.linalg.norm(self.cameras, axis=1, keepdims=True)

    def upper_hemisphere_leds(self, min_elevation_deg: float = 0.0) -> np.ndarray:
        """Indices of the LEDs at least ``min_elevation_deg`` above the sample's plane.

        With the default 0 this includes the 10 LEDs exactly on the horizon of
        the paper's dome (80 in all); they light the sample at grazing angle.
        """
        limit = np.sin(np.radians(min_elevation_deg)) - 1e-9
        return np.flatnonzero(self.light_directions[:, 2] >= limit)

    def nominal_cameras(self, width: int = 128, height: int = 96,
                        fov_deg: float = 20.0) -> list[PinholeCamera]:
        """The design's cameras: at their positions, aimed at the sample centre.

        What calibration starts from; the built dome differs by its build
        tolerances.
        """
        return [PinholeCamera.look_at(c, width=width, height=height, fov_deg=fov_deg)
                for c in self.cameras]

    # ------------------------------------------------------------- files
    def to_dict(self) -> dict:
        return {"format": "staf-dome", "version": 1, "radius_m": float(self.radius_m),
                "leds": self.leds.round(9).tolist(), "cameras": self.cameras.round(9).tolist()}

    def write(self, path: str | os.PathLike) -> Path:
        """Write a JSON dome description (atomically)."""
        return write_text_atomic(path, json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def read(cls, path: str | os.PathLike) -> DomeGeometry:
        """Read a dome description: JSON, or TOML with the same keys.

        Keys: ``radius_m`` (float), ``leds`` and ``cameras`` (lists of
        ``[x, y, z]`` in metres, dome frame: z up, sample at the origin).

        Raises
        ------
        InputError
            Naming the file and the key at fault.
        """
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: no such dome description")
        try:
            text = path.read_text()
            data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
        except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: not a readable dome description ({exc})") from None
        missing = [k for k in ("radius_m", "leds", "cameras") if k not in data]
        if missing:
            raise InputError(f"{path}: missing key(s) {', '.join(missing)}")
        try:
            return cls(np.asarray(data["leds"], dtype=np.float64),
                       np.asarray(data["cameras"], dtype=np.float64), float(data["radius_m"]))
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise InputError(f"{path}: malformed positions ({exc})") from None


def default_dome(radius_m: float = 0.5) -> DomeGeometry:
    """The paper's dome: 150 LEDs on the icosahedron's struts, 16 cameras above the sample."""
    vertices, edges = icosahedron(radius_m)
    fractions = np.arange(1, LEDS_PER_STRUT + 1) / (LEDS_PER_STRUT + 1)
    a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
    leds = (a[:, None] + fractions[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    upper = np.flatnonzero(vertices[:, 2] > 1e-9)  # zenith and upper ring
    upper_edges = edges[np.isin(edges[:, 0], upper) & np.isin(edges[:, 1], upper)]
    mid = 0.5 * (vertices[upper_edges[:, 0]] + vertices[upper_edges[:, 1]])
    mid *= radius_m / np.linalg.norm(mid, axis=1, keepdims=True)
    cameras = np.concatenate([vertices[upper], mid])
    return DomeGeometry(leds, cameras, radius_m)
