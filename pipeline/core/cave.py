"""Importer for the Columbia STAF database (the paper's public data).

A sample folder (``DESIGN.md`` section 4, "Columbia STAF database")::

    tvBTFss/
      tvBTFss-info.txt      "Texture Size: H x W" and "Sample tvBTFss-..." lines
      tvBTFss-time.txt      one "index:hours:minutes:seconds" line per frame
      TSparamNew/tvBTFss-TT-xx-TSparam-{Kd,Ks,Sigma}.exr    per frame TT
      SIM/                  optional: the published STAF fit
        tvBTFss-staf-{Kd,Ks,Sigma}-{A,B,C,D}.exr
        tvBTFss-staf-Kd-phi.txt      pphi_r: / pphi_g: / pphi_b: polynomial coefficients
        tvBTFss-staf-Ks-phi.txt      pphi_Ks: / pphi_S:

Conventions of the database and how they map onto :mod:`pipeline.core`:

- Clock times wrap past midnight: 24 h are added whenever the hour goes down
  from one line to the next. Frame times are normalized to [0, 1] with
  :meth:`TimeInfo.from_seconds`, so the real duration is kept.
- The stored "Sigma" is ``S = 1 / sigma^2`` (lobe ``exp(-S theta_h^2)``).
  The TSV-BRDF gets ``sigma = 1 / sqrt(S)``; ``S <= 0`` (no specular lobe) or
  non-finite input marks Ks and sigma of that pixel and frame invalid.
- The STAF factors are stored as ``p = A * phi((t - C) / B) + D``; since
  ``(t - C) / B = R t - O`` this is the paper's model with ``R = 1 / B`` and
  ``O = C / B``. phi is a polynomial (highest power first, as
  :func:`numpy.polyval`), sampled over its Eq. 3 domain
  ``J = [min(-O), max(R - O)]`` (over the valid pixels).
- The Sigma factors model ``S``, not sigma; the map from one to the other is
  nonlinear, so no STAF of sigma follows from them exactly. The ``sigma``
  channel of the imported :class:`StafModel` therefore holds the model of
  **S** as published, and ``model.metadata["sigma_model"]`` says so. Refit
  sigma from the TSV-BRDF stack when a model of sigma itself is needed.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .exr import read_exr
from .params import N_PARAMETERS, PARAMETER_NAMES
from .phi import PhiCurve
from .staf import StafModel
from .times import TimeInfo
from .tsv import TsvBrdf

__all__ = ["CAVE_FORMAT", "N_PHI_COEFFS", "SIGMA_MODEL_NOTE", "CaveSample", "read_cave_sample"]

#: ``metadata["format"]`` of everything this module imports.
CAVE_FORMAT = "columbia-staf"
#: Number of polynomial coefficients of each published phi (degree 6).
N_PHI_COEFFS = 7
#: ``StafModel.metadata["sigma_model"]``: what the sigma channel of an imported model holds.
SIGMA_MODEL_NOTE = "S = 1/sigma^2 (Columbia convention)"

_INFO_RE = re.compile(r"^(tvBTF(\d+))-info\.txt$")
_SIZE_RE = re.compile(r"texture\s+size\s*:?\s*(\d+)\s*[x*×]\s*(\d+)", re.IGNORECASE)
_SAMPLE_RE = re.compile(r"^\s*sample\s*:?\s*(\S.*?)\s*$", re.IGNORECASE)
_TIME_RE = re.compile(r"^\s*(\d+)\s*:\s*(\d+)\s*:\s*(\d+)\s*:\s*(\d+)\s*$")
_FRAME_RE = re.compile(r"^tvBTF(\d+)-(\d+)-([^-]+)-TSparam-(Kd|Ks|Sigma)\.exr$")
_KINDS = ("Kd", "Ks", "Sigma")
_FACTORS = ("A", "B", "C", "D")
#: (factor file kind, channel index in that file, phi file kind, phi key) per parameter.
_SIM_LAYOUT = (
    ("Kd", 0, "Kd", "pphi_r"),
    ("Kd", 1, "Kd", "pphi_g"),
    ("Kd", 2, "Kd", "pphi_b"),
    ("Ks", 0, "Ks", "pphi_ks"),
    ("Sigma", 0, "Ks", "pphi_s"),
)


@dataclass
class CaveSample:
    """One imported Columbia STAF database sample.

    Attributes
    ----------
    tsv
        The per-frame BRDF parameters, ``values`` ``(F, H, W, 5)`` float32 in
        :data:`PARAMETER_NAMES` order with ``sigma = 1 / sqrt(S)`` in radians,
        ``valid`` ``(F, H, W, 5)`` bool; frames in the order of their frame
        number TT, times from the time file.
    model
        The published STAF fit from ``SIM/`` (A, D, R, O ``(H, W, 5)``
        float32, R > 0; the sigma channel models S = 1/sigma^2, see the module
        docstring), or ``None`` when the folder has no ``SIM/``.
    name
        The sample's name from the info file's ``Sample`` line (e.g.
        ``"tvBTF12-wood"``), or the folder prefix (``"tvBTF12"``) without one.
    """

    tsv: TsvBrdf
    model: StafModel | None
    name: str


def read_cave_sample(src: str | os.PathLike, *, phi_samples: int = 256) -> CaveSample:
    """Import a Columbia STAF database sample folder.

    Parameters
    ----------
    src
        The sample folder (holding ``tvBTFss-info.txt``), or that info file.
    phi_samples
        Number of samples (>= 2) each polynomial phi is sampled with over J.

    Returns
    -------
    CaveSample
        ``tsv`` (``(F, H, W, 5)``), ``model`` (``None`` without ``SIM/``) and
        ``name``. ``tsv.metadata`` holds the source folder, the sample name
        and id, the frame numbers TT, the index column and clock time of each
        time-file line, and the count of invalid values per parameter;
        ``model.metadata`` holds the phi polynomials, the number of pixels per
        parameter whose factors were unusable (``B <= 0`` or non-finite; those
        are marked invalid and filled with ``A = 0, R = 1, O = 0``) and
        :data:`SIGMA_MODEL_NOTE`.

    Raises
    ------
    InputError
        With a one-line message naming the file (and frame or pixel) that is
        missing, malformed or inconsistent.
    """
    if phi_samples < 2:
        raise InputError(f"phi_samples must be at least 2, got {phi_samples}")
    root = Path(src)
    if root.is_file() and _INFO_RE.match(root.name):
        root = root.parent
    if not root.is_dir():
        raise InputError(f"{root}: no such Columbia STAF sample folder")
    info_files = sorted(p for p in root.iterdir() if _INFO_RE.match(p.name) and p.is_file())
    if not info_files:
        raise InputError(f"{root}: no tvBTFss-info.txt (not a Columbia STAF sample folder)")
    if len(info_files) > 1:
        raise InputError(f"{root}: several info files ({', '.join(p.name for p in info_files)}); "
                         "one sample per folder")
    info_file = info_files[0]
    prefix, number = _INFO_RE.match(info_file.name).groups()
    number = int(number)

    (height, width), sample_line = _read_info(info_file)
    name = sample_line or prefix
    time_file = root / f"{prefix}-time.txt"
    seconds, index_column, clock = _read_times(time_file)
    frames = _find_frames(root / "TSparamNew", number, prefix)
    if len(frames) != seconds.size:
        raise InputError(
            f"{time_file}: {seconds.size} time lines but {root / 'TSparamNew'} has "
            f"{len(frames)} frames (TT {frames[0][0]:02d} to {frames[-1][0]:02d})"
        )
    try:
        time = TimeInfo.from_seconds(seconds)
    except InputError as exc:
        raise InputError(f"{time_file}: {exc}") from None

    values, valid = _read_frames(frames, (height, width), info_file)
    metadata = {
        "format": CAVE_FORMAT,
        "source": str(root),
        "sample": name,
        "sample_id": prefix,
        "frame_numbers": [tt for tt, _ in frames],
        "time_index": index_column,
        "clock": clock,
        "sigma": "sigma = 1/sqrt(S) of the stored Sigma S = 1/sigma^2; S <= 0: no lobe, "
                 "Ks and sigma invalid",
        "invalid_values": {p: int((~valid[..., k]).sum()) for k, p in enumerate(PARAMETER_NAMES)},
    }
    tsv = TsvBrdf(values, valid, time, metadata)

    model = None
    if (root / "SIM").is_dir():
        model = _read_sim(root / "SIM", prefix, (height, width), info_file, time, phi_samples)
        model.metadata.update(source=str(root), sample=name, sample_id=prefix)
    return CaveSample(tsv=tsv, model=model, name=name)


# ---------------------------------------------------------------------- text files
def _read_text(file: Path) -> list[str]:
    if not file.is_file():
        raise InputError(f"{file}: no such file")
    try:
        return file.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise InputError(f"{file}: cannot be read ({exc.strerror or exc})") from None


def _read_info(file: Path) -> tuple[tuple[int, int], str | None]:
    """``((H, W), sample name or None)`` from an info file."""
    size = sample = None
    for line in _read_text(file):
        m = _SIZE_RE.search(line)
        if m and size is None:
            size = (int(m.group(1)), int(m.group(2)))
            continue
        m = _SAMPLE_RE.match(line)
        if m and sample is None:
            sample = m.group(1)
    if size is None:
        raise InputError(f"{file}: no 'Texture Size: H x W' line")
    if min(size) < 1:
        raise InputError(f"{file}: invalid texture size {size[0]} x {size[1]}")
    return size, sample


def _read_times(file: Path) -> tuple[np.ndarray, list[int], list[str]]:
    """Seconds since the first line's midnight, index column and clock strings.

    Blank lines are skipped. Hours wrap past midnight: whenever the hour is
    lower than on the previous line, 24 h more are added from there on.
    """
    rows = []
    for n, line in enumerate(_read_text(file), start=1):
        if not line.strip():
            continue
        m = _TIME_RE.match(line)
        if not m:
            raise InputError(f"{file}: line {n} is {line.strip()!r}, expected "
                             "'index:hours:minutes:seconds' (four integers)")
        idx, h, mi, s = (int(g) for g in m.groups())
        if mi > 59 or s > 59:
            raise InputError(f"{file}: line {n} has an invalid clock time {h}:{mi:02d}:{s:02d}")
        rows.append((idx, h, mi, s))
    if not rows:
        raise InputError(f"{file}: no time lines")
    arr = np.asarray(rows, dtype=np.int64)
    hours = arr[:, 1]
    days = np.concatenate([[0], np.cumsum(np.diff(hours) < 0)])
    seconds = ((hours + 24 * days) * 3600 + arr[:, 2] * 60 + arr[:, 3]).astype(np.float64)
    clock = [f"{h:02d}:{mi:02d}:{s:02d}" for _, h, mi, s in rows]
    return seconds, [int(i) for i in arr[:, 0]], clock


def _parse_phi_file(file: Path, keys: tuple[str, ...]) -> dict[str, tuple[float, ...]]:
    """Polynomial coefficients (highest power first) of each ``key:`` line (case-insensitive)."""
    found: dict[str, tuple[float, ...]] = {}
    for n, line in enumerate(_read_text(file), start=1):
        text = line.strip()
        if not text or text.startswith("#") or ":" not in text:
            continue
        key, _, rest = text.partition(":")
        key = key.strip().lower()
        if key not in keys:
            continue
        if key in found:
            raise InputError(f"{file}: line {n} repeats {key}")
        tokens = [t for t in re.split(r"[\s,;]+", rest.strip().strip("[]()")) if t]
        try:
            coeffs = tuple(float(t) for t in tokens)
        except ValueError:
            raise InputError(f"{file}: line {n} ({key}) has a non-numeric coefficient in "
                             f"{rest.strip()!r}") from None
        if len(coeffs) != N_PHI_COEFFS:
            raise InputError(f"{file}: line {n} ({key}) has {len(coeffs)} coefficients, "
                             f"expected {N_PHI_COEFFS}")
        if not all(np.isfinite(coeffs)):
            raise InputError(f"{file}: line {n} ({key}) has a non-finite coefficient")
        found[key] = coeffs
    missing = [k for k in keys if k not in found]
    if missing:
        raise InputError(f"{file}: no {', '.join(k + ':' for k in missing)} line")
    return found


# ---------------------------------------------------------------------- images
def _channel_key(name: str) -> str:
    """Last component of a channel name, upper case (``"Kd.R"`` -> ``"R"``)."""
    return name.rsplit(".", 1)[-1].upper()


def _rgb(file: Path, what: str) -> np.ndarray:
    """``(H, W, 3)`` R, G, B channels of an EXR."""
    channels = read_exr(file)
    by_key = {}
    for ch in sorted(channels):
        by_key.setdefault(_channel_key(ch), channels[ch])
    missing = [c for c in "RGB" if c not in by_key]
    if missing:
        raise InputError(f"{file}: {what} has no channel(s) {', '.join(missing)} "
                         f"(has {', '.join(sorted(channels)) or 'none'})")
    return np.stack([by_key[c] for c in "RGB"], axis=-1)


def _scalar(file: Path) -> np.ndarray:
    """``(H, W)`` first channel of an EXR: R, else Y, else the first name in sorted order."""
    channels = read_exr(file)
    if not channels:
        raise InputError(f"{file}: EXR has no channels")
    names = sorted(channels)
    for want in ("R", "Y"):
        for ch in names:
            if _channel_key(ch) == want:
                return channels[ch]
    return channels[names[0]]


def _check_size(arr: np.ndarray, size: tuple[int, int], file: Path, where: str,
                info_file: Path) -> None:
    if arr.shape[:2] != size:
        raise InputError(
            f"{file}: {where} is {arr.shape[0]} x {arr.shape[1]} pixels (H x W) but "
            f"{info_file.name} says Texture Size {size[0]} x {size[1]}"
        )


def _find_frames(folder: Path, number: int, prefix: str) -> list[tuple[int, dict[str, Path]]]:
    """``[(TT, {"Kd": path, "Ks": path, "Sigma": path}), ...]`` sorted by TT."""
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder (the per-frame TSparam EXR files)")
    frames: dict[int, dict[str, Path]] = {}
    tokens: dict[int, str] = {}
    for path in sorted(folder.iterdir()):
        m = _FRAME_RE.match(path.name)
        if not m:
            continue
        sample, tt, token, kind = m.groups()
        if int(sample) != number:
            raise InputError(f"{path}: belongs to sample tvBTF{sample}, folder is {prefix}")
        tt = int(tt)
        entry = frames.setdefault(tt, {})
        if kind in entry:
            raise InputError(f"{path}: frame {tt:02d} has two {kind} files "
                             f"({entry[kind].name} and {path.name})")
        entry[kind] = path
        tokens.setdefault(tt, token)
    if not frames:
        raise InputError(f"{folder}: no {prefix}-TT-xx-TSparam-{{Kd,Ks,Sigma}}.exr files")
    for tt in sorted(frames):
        missing = [k for k in _KINDS if k not in frames[tt]]
        if missing:
            expected = folder / f"{prefix}-{tt:02d}-{tokens[tt]}-TSparam-{missing[0]}.exr"
            raise InputError(f"{expected}: frame {tt:02d} has no {' or '.join(missing)} file")
    return [(tt, frames[tt]) for tt in sorted(frames)]


def _read_frames(frames, size: tuple[int, int], info_file: Path):
    """``values, valid`` ``(F, H, W, 5)`` of the per-frame TSparam files."""
    n = len(frames)
    values = np.empty((n, *size, N_PARAMETERS), np.float32)
    for f, (tt, files) in enumerate(frames):
        where = f"frame {tt:02d}"
        kd = _rgb(files["Kd"], "Kd")
        _check_size(kd, size, files["Kd"], where, info_file)
        ks = _scalar(files["Ks"])
        _check_size(ks, size, files["Ks"], where, info_file)
        s = _scalar(files["Sigma"])
        _check_size(s, size, files["Sigma"], where, info_file)
        values[f, ..., 0:3] = kd
        values[f, ..., 3] = ks
        values[f, ..., 4] = s  # S for now; converted below
    valid = np.isfinite(values)
    S = values[..., 4].astype(np.float64)
    lobe = np.isfinite(S) & (S > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        values[..., 4] = np.where(lobe, 1.0 / np.sqrt(np.where(lobe, S, 1.0)), np.nan)
    valid[..., 3] &= lobe
    valid[..., 4] = lobe & np.isfinite(values[..., 4]) & (values[..., 4] > 0)
    return values, valid


# ---------------------------------------------------------------------- SIM (STAF fit)
def _read_sim(folder: Path, prefix: str, size: tuple[int, int], info_file: Path,
              time: TimeInfo, phi_samples: int) -> StafModel:
    factors: dict[tuple[str, str], np.ndarray] = {}
    for kind in _KINDS:
        for fac in _FACTORS:
            file = folder / f"{prefix}-staf-{kind}-{fac}.exr"
            if not file.is_file():
                raise InputError(f"{file}: no such file (SIM/ needs A, B, C, D of Kd, Ks, Sigma)")
            arr = _rgb(file, f"Kd factor {fac}") if kind == "Kd" else _scalar(file)[..., None]
            _check_size(arr, size, file, f"factor {fac}", info_file)
            factors[kind, fac] = arr.astype(np.float64)
    phi_kd = _parse_phi_file(folder / f"{prefix}-staf-Kd-phi.txt", ("pphi_r", "pphi_g", "pphi_b"))
    phi_ks = _parse_phi_file(folder / f"{prefix}-staf-Ks-phi.txt", ("pphi_ks", "pphi_s"))
    polys = {**phi_kd, **phi_ks}

    shape = (*size, N_PARAMETERS)
    A, D, R, O = (np.empty(shape, np.float64) for _ in range(4))
    ok = np.empty(shape, bool)
    for k, (kind, c, _, _) in enumerate(_SIM_LAYOUT):
        a, b, cc, d = (factors[kind, fac][..., c] for fac in _FACTORS)
        good = np.isfinite(a) & np.isfinite(b) & np.isfinite(cc) & np.isfinite(d) & (b > 0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            r = np.where(good, 1.0 / np.where(good, b, 1.0), 1.0)
            o = np.where(good, cc * r, 0.0)
        good &= np.isfinite(r) & np.isfinite(o) & (r > 0)
        A[..., k] = np.where(good, a, 0.0)
        D[..., k] = np.where(np.isfinite(d), d, 0.0)
        R[..., k] = np.where(good, r, 1.0)
        O[..., k] = np.where(good, o, 0.0)
        ok[..., k] = good
    # float32 before J so that J covers exactly the effective times the model computes.
    R32, O32 = R.astype(np.float32), O.astype(np.float32)
    bad32 = ~(R32 > 0)  # a tiny positive R may round to 0 in float32
    R32[bad32], O32[bad32] = 1.0, 0.0
    ok &= ~bad32
    A[bad32] = 0.0

    phi = []
    domains = {}
    for k, (_, _, _, key) in enumerate(_SIM_LAYOUT):
        m = ok[..., k]
        if m.any():
            r, o = R32[..., k][m].astype(np.float64), O32[..., k][m].astype(np.float64)
            j0, j1 = float(np.min(-o)), float(np.max(r - o))
        else:
            j0, j1 = 0.0, 1.0
        if not j1 > j0:  # cannot happen with R > 0, guards rounding
            j1 = j0 + 1e-6
        domains[PARAMETER_NAMES[k]] = [j0, j1]
        phi.append(PhiCurve.from_polynomial(polys[key], (j0, j1), n=phi_samples))

    metadata = {
        "format": CAVE_FORMAT,
        "model": "p = A * phi((t - C) / B) + D with R = 1/B, O = C/B",
        "sigma_model": SIGMA_MODEL_NOTE,
        "phi_polynomials": {p: list(polys[key]) for p, (*_, key) in
                            zip(PARAMETER_NAMES, _SIM_LAYOUT, strict=True)},
        "phi_domains": domains,
        "invalid_pixels": {p: int((~ok[..., k]).sum()) for k, p in enumerate(PARAMETER_NAMES)},
        "invalid_fill": "A = 0, R = 1, O = 0 (D kept where finite, else 0)",
    }
    identifiable = ok & (A != 0)
    return StafModel(A=A, D=D, R=R32, O=O32, phi=tuple(phi), time=time,
                     confidence=ok.astype(np.float32), valid=ok, identifiable=identifiable,
                     metadata=metadata)
