"""The TSV-BRDF stack: per-frame, per-pixel BRDF parameters (paper section 4.2).

Folder format (``docs/formats.md``)::

    TSV_DIR/
      tsv.json                 format, size, parameter order, frame files, metadata
      times.json               normalized global times, duration, start
      frames/frame_0000.exr    channels Kd.R Kd.G Kd.B Ks sigma (float32)
                               and mask.Kd.R ... mask.sigma (half, 1 = valid)
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .exr import read_exr, write_exr
from .folders import atomic_output_dir, read_header, read_json_object
from .params import N_PARAMETERS, PARAMETER_NAMES
from .times import TimeInfo

TSV_FORMAT = "staf-tsvbrdf"
TSV_VERSION = 1


@dataclass
class TsvBrdf:
    """A time-varying spatially-varying BRDF, one parametric BRDF per pixel and frame.

    Attributes
    ----------
    values
        ``(F, H, W, 5)`` float32, parameters in :data:`PARAMETER_NAMES` order,
        white-standard-normalized units. May hold NaN where ``valid`` is False.
    valid
        ``(F, H, W, 5)`` bool, True where a parameter was determined by the
        measurements (False: missing, saturated, unfittable).
    time
        Frame times; ``time.n_frames == F``.
    metadata
        Free-form provenance (source, process, capture settings).
    path
        The folder it was read from (None when built in memory): where workers
        of a cluster read it themselves.
    """

    values: np.ndarray
    valid: np.ndarray
    time: TimeInfo
    metadata: dict = field(default_factory=dict)
    path: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        self.values = np.asarray(self.values, dtype=np.float32)
        if self.values.ndim != 4 or self.values.shape[-1] != N_PARAMETERS:
            raise InputError(
                f"TSV-BRDF: values must be (frames, H, W, {N_PARAMETERS}), got {self.values.shape}"
            )
        self.valid = np.asarray(self.valid, dtype=bool)
        if self.valid.shape != self.values.shape:
            raise InputError(
                f"TSV-BRDF: mask shape {self.valid.shape} != values shape {self.values.shape}"
            )
        if self.time.n_frames != self.values.shape[0]:
            raise InputError(
                f"TSV-BRDF: {self.values.shape[0]} frames but {self.time.n_frames} frame times"
            )

    @classmethod
    def from_values(cls, values, time: TimeInfo, metadata: dict | None = None) -> TsvBrdf:
        """Stack whose mask is True wherever a value is finite."""
        values = np.asarray(values, dtype=np.float32)
        return cls(values, np.isfinite(values), time, dict(metadata or {}))

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return tuple(self.values.shape[1:3])

    def write(self, path: str | os.PathLike, *, overwrite: bool = False,
              frame_channels: Mapping[str, np.ndarray] | None = None,
              files: Mapping[str, str] | None = None) -> Path:
        """Write the folder format atomically; returns ``path``.

        Parameters
        ----------
        frame_channels
            Extra per-frame channels, name -> ``(F, H, W)`` array, stored in
            each frame's EXR beside the parameters (readers ignore them).
        files
            Extra text files, name -> content (a fit's report).
        """
        extra = dict(frame_channels or {})
        for name, arr in extra.items():
            if np.shape(arr) != self.values.shape[:3]:
                raise InputError(f"TSV-BRDF: extra channel {name} is {np.shape(arr)}, "
                                 f"expected {self.values.shape[:3]}")

        def frames():
            for f in range(self.n_frames):
                channels = {name: arr[f] for name, arr in extra.items()}
                yield self.values[f], self.valid[f], channels

        return TsvBrdf.write_frames(path, frames(), self.time, self.metadata, shape=self.shape,
                                    overwrite=overwrite, files=files)

    @staticmethod
    def write_frames(path: str | os.PathLike, frames, time: TimeInfo, metadata: dict,
                     *, shape: tuple[int, int], overwrite: bool = False,
                     files: Mapping[str, str] | None = None) -> Path:
        """Write the folder format from frames made one at a time; returns ``path``.

        For stacks larger than memory: only one frame is held. Atomic like
        :meth:`write` (nothing appears unless every frame was written).

        Parameters
        ----------
        frames
            Iterable of ``(values, valid, extra)``: ``(H, W, 5)`` float32
            values, ``(H, W, 5)`` bool validity, and a dict of extra ``(H, W)``
            channels (may be empty), one per frame of ``time``.
        """
        path = Path(path)
        h, w = shape
        with atomic_output_dir(path, overwrite=overwrite) as staging:
            for name, text in (files or {}).items():
                (staging / name).write_text(text)
            (staging / "frames").mkdir()
            names = []
            for f, (values, valid, extra) in enumerate(frames):
                if np.shape(values) != (h, w, N_PARAMETERS) or np.shape(valid) != np.shape(values):
                    raise InputError(f"TSV-BRDF: frame {f} is {np.shape(values)} with mask "
                                     f"{np.shape(valid)}, expected {(h, w, N_PARAMETERS)}")
                name = f"frames/frame_{f:04d}.exr"
                channels = {p: values[..., k] for k, p in enumerate(PARAMETER_NAMES)}
                for k, p in enumerate(PARAMETER_NAMES):
                    channels[f"mask.{p}"] = np.asarray(valid[..., k], bool)
                for extra_name, arr in extra.items():
                    channels[extra_name] = np.asarray(arr, np.float32)
                write_exr(staging / name, channels)
                names.append(name)
            if len(names) != time.n_frames:
                raise InputError(f"TSV-BRDF: {len(names)} frames written for "
                                 f"{time.n_frames} frame times")
            header = {
                "format": TSV_FORMAT,
                "version": TSV_VERSION,
                "parameters": list(PARAMETER_NAMES),
                "height": h,
                "width": w,
                "frames": names,
                "metadata": metadata,
            }
            (staging / "tsv.json").write_text(json.dumps(header, indent=2) + "\n")
            (staging / "times.json").write_text(json.dumps(time.to_json(), indent=2) + "\n")
        return path

    @staticmethod
    def read_header(path: str | os.PathLike) -> TsvHeader:
        """What a TSV-BRDF folder holds without its frames (for a client that hands the
        frames to workers): size, frame files, times, metadata, path."""
        path = Path(path)
        header = read_header(path / "tsv.json", TSV_FORMAT, TSV_VERSION, "TSV-BRDF")
        time = TimeInfo.from_json(read_json_object(path / "times.json"), str(path / "times.json"))
        frames = header.get("frames") or []
        if len(frames) != time.n_frames:
            raise InputError(f"{path}: tsv.json lists {len(frames)} frames, times.json "
                             f"{time.n_frames}")
        return TsvHeader(_header_shape(header, path / "tsv.json"),
                         _frame_files(frames, path), time, header.get("metadata") or {},
                         str(path.resolve()))

    @classmethod
    def read(cls, path: str | os.PathLike) -> TsvBrdf:
        """Read a TSV-BRDF folder.

        Non-finite values are marked invalid whatever the stored mask says.

        Raises
        ------
        InputError
            Naming the file (and frame) that is missing or inconsistent.
        """
        path = Path(path)
        head = TsvBrdf.read_header(path)
        frames, time = head.frames, head.time
        h, w = head.shape
        values = np.empty((len(frames), h, w, N_PARAMETERS), np.float32)
        valid = np.empty(values.shape, bool)

        def read_frame(f: int) -> None:
            file = path / frames[f]
            frame_values, frame_valid = frame_parameters(read_exr(file), file, f)
            if frame_values.shape[:2] != (h, w):
                raise InputError(f"{file}: frame {f} is {frame_values.shape[1]}x"
                                 f"{frame_values.shape[0]}, tsv.json says {w}x{h}")
            values[f], valid[f] = frame_values, frame_valid

        # OpenImageIO decodes without the GIL: frames in threads read 2.3x faster here
        # (400x400x30 on 2 cores: 0.94 -> 0.41 s). The first failing frame is named.
        with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
            for done in [pool.submit(read_frame, f) for f in range(len(frames))]:
                done.result()
        return cls(values, valid, time, head.metadata, head.path)


def _header_shape(header: dict, file: Path) -> tuple[int, int]:
    """``(height, width)`` of a header: positive integers, or an error naming ``file``."""
    dims = []
    for key in ("height", "width"):
        value = header.get(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise InputError(f"{file}: {key} must be a positive integer, got {value!r}")
        dims.append(value)
    params = header.get("parameters")
    if params is not None and list(params) != list(PARAMETER_NAMES):
        raise InputError(f"{file}: parameters {params!r}: expected {list(PARAMETER_NAMES)}")
    return dims[0], dims[1]


def _frame_files(frames, folder: Path) -> list[str]:
    """The frame paths of a header, each inside ``folder`` (a header names its own frames,
    never a file elsewhere on the machine)."""
    root = folder.resolve()
    for f, name in enumerate(frames):
        if not isinstance(name, str) or not name:
            raise InputError(f"{folder / 'tsv.json'}: frame {f}: {name!r} is not a file name")
        target = (folder / name).resolve()
        if Path(name).is_absolute() or not target.is_relative_to(root):
            raise InputError(f"{folder / 'tsv.json'}: frame {f}: {name!r} is outside the "
                             "TSV folder")
    return list(frames)


def frame_parameters(channels: Mapping[str, np.ndarray], file, f: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The parameters of frame ``f`` from its EXR channels (a whole frame or a band of
    rows): ``(rows, W, 5)`` float32 values and bool validity.

    Validity is the stored ``mask.<parameter>`` (or a single ``mask``) channel,
    True without one; non-finite values are invalid whatever it says.

    Raises
    ------
    InputError
        Naming ``file`` and the frame when a parameter's channel is missing or
        the channels differ in size.
    """
    missing = [p for p in PARAMETER_NAMES if p not in channels]
    if missing:
        raise InputError(f"{file}: frame {f} has no channel {missing[0]}")
    if len({np.shape(channels[p]) for p in PARAMETER_NAMES}) > 1:
        raise InputError(f"{file}: frame {f} has parameter channels of different sizes")
    values = np.stack([channels[p] for p in PARAMETER_NAMES], axis=-1).astype(np.float32)
    valid = np.ones(values.shape, bool)
    for k, p in enumerate(PARAMETER_NAMES):
        mask = channels.get(f"mask.{p}", channels.get("mask"))
        if mask is not None:
            valid[..., k] = mask > 0.5
    return values, valid & np.isfinite(values)


@dataclass
class TsvHeader:
    """A TSV-BRDF folder's description without its frames (:meth:`TsvBrdf.read_header`)."""

    shape: tuple[int, int]
    frames: list  # the frame files, relative to the folder
    time: TimeInfo
    metadata: dict
    path: str

    @property
    def n_frames(self) -> int:
        return len(self.frames)
