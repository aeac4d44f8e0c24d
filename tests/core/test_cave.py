"""Columbia STAF database importer (pipeline.core.cave) on small written fixtures."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.cave import SIGMA_MODEL_NOTE, read_cave_sample
from pipeline.core.errors import InputError
from pipeline.core.exr import write_exr
from pipeline.core.params import PARAMETER_NAMES

H, W = 6, 5  # non-square, so a transposed read fails
PREFIX = "tvBTF12"
CLOCK = ["10:00:00", "11:00:00", "13:00:00"]  # 0, 3600, 10800 s -> t = 0, 1/3, 1
PHI = {
    "pphi_r": [0.01, -0.02, 0.03, -0.05, 0.1, 1.0, 0.0],
    "pphi_g": [0.0, 0.0, 0.0, 0.0, -0.3, 0.8, 0.1],
    "pphi_b": [0.02, 0.0, -0.01, 0.0, 0.2, 0.5, -0.1],
    "pphi_Ks": [0.0, 0.0, 0.0, 0.1, 0.0, -1.0, 2.0],
    "pphi_S": [0.0, 0.0, 0.0, 0.0, 0.5, 2.0, 5.0],
}


def _grid():
    return np.mgrid[0:H, 0:W].astype(np.float32)


def kd_truth(f: int) -> np.ndarray:
    """(H, W, 3): differs by row, column, channel and frame."""
    y, x = _grid()
    return np.stack([0.05 + 0.02 * y + 0.003 * x + 0.1 * f + 0.25 * c for c in range(3)], -1)


def ks_truth(f: int) -> np.ndarray:
    y, x = _grid()
    return (1.0 + 0.5 * y - 0.1 * x + f).astype(np.float32)


def s_truth(f: int) -> np.ndarray:
    """S = 1/sigma^2, all positive."""
    y, x = _grid()
    return (10.0 + 7.0 * y + 3.0 * x + 2.0 * f).astype(np.float32)


def sim_factors():
    """{kind: {factor: (H, W, c)}} with B > 0 everywhere."""
    y, x = _grid()
    out = {}
    for kind, nc in (("Kd", 3), ("Ks", 1), ("Sigma", 1)):
        chans = range(nc)
        out[kind] = {
            "A": np.stack([0.5 + 0.05 * y + 0.01 * x + 0.1 * c for c in chans], -1),
            "B": np.stack([0.8 + 0.1 * y + 0.03 * x + 0.05 * c for c in chans], -1),
            "C": np.stack([-0.2 + 0.06 * y - 0.02 * x + 0.03 * c for c in chans], -1),
            "D": np.stack([0.1 - 0.01 * y + 0.02 * x + 0.05 * c for c in chans], -1),
        }
    return out


def write_sample(
    root: Path,
    *,
    n_frames: int = 3,
    clock: list[str] | None = None,
    info_size: tuple[int, int] = (H, W),
    S=None,
    sim: bool = False,
    factors=None,
    frame_numbers=None,
    tokens=None,
) -> Path:
    """Write a sample folder in the Columbia STAF database layout."""
    root.mkdir(parents=True, exist_ok=True)
    (root / f"{PREFIX}-info.txt").write_text(
        f"Texture Size: {info_size[0]} x {info_size[1]}\nSample {PREFIX}-test-wood\n"
    )
    clock = CLOCK if clock is None else clock
    (root / f"{PREFIX}-time.txt").write_text(
        "".join(f"{i + 1}:{c}\n" for i, c in enumerate(clock))
    )
    frame_numbers = frame_numbers or list(range(1, n_frames + 1))
    tokens = tokens or ["xx"] * n_frames
    ts = root / "TSparamNew"
    ts.mkdir()
    # written in reverse order so that directory order does not give frame order
    for f in reversed(range(n_frames)):
        base = ts / f"{PREFIX}-{frame_numbers[f]:02d}-{tokens[f]}-TSparam"
        kd = kd_truth(f)
        write_exr(f"{base}-Kd.exr", {"R": kd[..., 0], "G": kd[..., 1], "B": kd[..., 2]})
        write_exr(f"{base}-Ks.exr", {"R": ks_truth(f)})
        write_exr(f"{base}-Sigma.exr", {"R": s_truth(f) if S is None else S[f]})
    if sim:
        write_sim(root / "SIM", factors or sim_factors())
    return root


def write_sim(folder: Path, factors, *, kd_phi_sep: str = ", ") -> None:
    folder.mkdir()
    for kind, maps in factors.items():
        for fac, arr in maps.items():
            file = folder / f"{PREFIX}-staf-{kind}-{fac}.exr"
            if arr.shape[-1] == 3:
                write_exr(file, {"R": arr[..., 0], "G": arr[..., 1], "B": arr[..., 2]})
            else:
                write_exr(file, {"R": arr[..., 0]})

    def line(key):
        sep = kd_phi_sep if key in ("pphi_r", "pphi_b") else " "
        return f"{key}: " + sep.join(repr(c) for c in PHI[key]) + "\n"

    (folder / f"{PREFIX}-staf-Kd-phi.txt").write_text(
        "".join(line(k) for k in ("pphi_r", "pphi_g", "pphi_b"))
    )
    (folder / f"{PREFIX}-staf-Ks-phi.txt").write_text(line("pphi_Ks") + line("pphi_S"))


def ts_file(root: Path, tt: int, kind: str, token: str = "xx") -> Path:
    return root / "TSparamNew" / f"{PREFIX}-{tt:02d}-{token}-TSparam-{kind}.exr"


# ---------------------------------------------------------------------- TSV-BRDF
def test_values_kd_ks_sigma(tmp_path):
    root = write_sample(tmp_path / PREFIX)
    sample = read_cave_sample(root)
    tsv = sample.tsv
    assert sample.name == f"{PREFIX}-test-wood"
    assert sample.model is None
    assert tsv.values.shape == (3, H, W, 5)
    assert tsv.values.dtype == np.float32
    assert tsv.valid.all()
    for f in range(3):
        np.testing.assert_allclose(tsv.values[f, ..., :3], kd_truth(f), rtol=1e-6)
        np.testing.assert_allclose(tsv.values[f, ..., 3], ks_truth(f), rtol=1e-6)
        np.testing.assert_allclose(tsv.values[f, ..., 4], 1 / np.sqrt(s_truth(f)), rtol=1e-6)
    # one pixel pinned by hand: frame 1, row 4, column 1 (orientation)
    assert tsv.values[1, 4, 1, 0] == pytest.approx(0.05 + 0.08 + 0.003 + 0.1, rel=1e-6)
    assert tsv.values[1, 4, 1, 4] == pytest.approx(1 / np.sqrt(10 + 28 + 3 + 2), rel=1e-6)
    assert tsv.metadata["sample_id"] == PREFIX
    assert tsv.metadata["frame_numbers"] == [1, 2, 3]
    np.testing.assert_allclose(tsv.time.times, [0, 1 / 3, 1])
    assert tsv.time.duration_s == pytest.approx(10800)


def test_accepts_info_file_path_and_any_token(tmp_path):
    root = write_sample(tmp_path / PREFIX, tokens=["00", "a1", "x"])
    sample = read_cave_sample(root / f"{PREFIX}-info.txt")
    np.testing.assert_allclose(sample.tsv.values[2, ..., 3], ks_truth(2), rtol=1e-6)


def test_frames_ordered_by_number_not_name(tmp_path):
    # frame numbers 2, 9, 10: lexical order of the names would be 10, 2, 9
    root = write_sample(tmp_path / PREFIX, frame_numbers=[2, 9, 10], tokens=["xx", "yy", "zz"])
    tsv = read_cave_sample(root).tsv
    assert tsv.metadata["frame_numbers"] == [2, 9, 10]
    for f in range(3):
        np.testing.assert_allclose(tsv.values[f, ..., 3], ks_truth(f), rtol=1e-6)


def test_s_not_positive_marks_ks_sigma_invalid(tmp_path):
    S = np.stack([s_truth(f) for f in range(3)])
    S[0, 2, 3] = 0.0
    S[1, 5, 0] = -4.0
    S[2, 0, 4] = np.nan
    root = write_sample(tmp_path / PREFIX, S=S)
    tsv = read_cave_sample(root).tsv
    bad = [(0, 2, 3), (1, 5, 0), (2, 0, 4)]
    expected = np.ones((3, H, W), bool)
    for f, y, x in bad:
        expected[f, y, x] = False
        assert not tsv.valid[f, y, x, 3]
        assert not tsv.valid[f, y, x, 4]
        assert tsv.valid[f, y, x, :3].all()
    np.testing.assert_array_equal(tsv.valid[..., 4], expected)
    np.testing.assert_array_equal(tsv.valid[..., 3], expected)
    assert tsv.valid[..., :3].all()
    np.testing.assert_allclose(tsv.values[..., 4][expected], 1 / np.sqrt(S[expected]), rtol=1e-6)
    assert np.isnan(tsv.values[..., 4][~expected]).all()
    assert tsv.metadata["invalid_values"]["sigma"] == 3


def test_non_finite_kd_is_invalid(tmp_path):
    root = write_sample(tmp_path / PREFIX)
    kd = kd_truth(1)
    kd[3, 2, 1] = np.inf
    write_exr(ts_file(root, 2, "Kd"), {"R": kd[..., 0], "G": kd[..., 1], "B": kd[..., 2]})
    tsv = read_cave_sample(root).tsv
    assert not tsv.valid[1, 3, 2, 1]
    assert tsv.valid.sum() == tsv.valid.size - 1


def test_scalar_channel_names(tmp_path):
    root = write_sample(tmp_path / PREFIX)
    write_exr(ts_file(root, 1, "Ks"), {"Y": ks_truth(0)})
    junk = np.full((H, W), 99.0, np.float32)
    write_exr(ts_file(root, 1, "Sigma"), {"R": s_truth(0), "G": junk, "B": junk})
    tsv = read_cave_sample(root).tsv
    np.testing.assert_allclose(tsv.values[0, ..., 3], ks_truth(0), rtol=1e-6)
    np.testing.assert_allclose(tsv.values[0, ..., 4], 1 / np.sqrt(s_truth(0)), rtol=1e-6)


def test_time_wraps_past_midnight(tmp_path):
    root = write_sample(tmp_path / PREFIX, clock=["23:30:00", "00:15:00", "01:00:00"])
    time = read_cave_sample(root).tsv.time
    assert np.all(np.diff(time.times) > 0)
    np.testing.assert_allclose(time.times, [0.0, 0.5, 1.0])
    assert time.duration_s == pytest.approx(5400)


# ---------------------------------------------------------------------- SIM
def test_sim_import_r_o_and_evaluation(tmp_path):
    factors = sim_factors()
    root = write_sample(tmp_path / PREFIX, sim=True, factors=factors)
    sample = read_cave_sample(root)
    model = sample.model
    assert model is not None
    assert model.shape == (H, W)
    assert model.metadata["sigma_model"] == SIGMA_MODEL_NOTE
    assert model.valid.all()
    assert model.time.n_frames == 3
    layout = [("Kd", 0, "pphi_r"), ("Kd", 1, "pphi_g"), ("Kd", 2, "pphi_b"),
              ("Ks", 0, "pphi_Ks"), ("Sigma", 0, "pphi_S")]
    for k, (kind, c, key) in enumerate(layout):
        a, b, cc, d = (factors[kind][fac][..., c] for fac in "ABCD")
        np.testing.assert_allclose(model.A[..., k], a, rtol=1e-6)
        np.testing.assert_allclose(model.D[..., k], d, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(model.R[..., k], 1 / b, rtol=1e-6)
        np.testing.assert_allclose(model.O[..., k], cc / b, rtol=1e-5, atol=1e-7)
        r, o = 1 / b, cc / b
        j0, j1 = model.domain(k)
        assert j0 == pytest.approx(np.min(-o), rel=1e-5, abs=1e-6)
        assert j1 == pytest.approx(np.max(r - o), rel=1e-5, abs=1e-6)
        assert model.phi[k].poly == tuple(PHI[key])
    for t in [*sample.tsv.time.times, 0.37]:
        got = model.evaluate(float(t), clamp=False)  # the polynomials as imported
        for k, (kind, c, key) in enumerate(layout):
            a, b, cc, d = (factors[kind][fac][..., c].astype(np.float64) for fac in "ABCD")
            want = a * np.polyval(PHI[key], (t - cc) / b) + d
            np.testing.assert_allclose(got[..., k], want, rtol=1e-4, atol=1e-4,
                                       err_msg=f"{PARAMETER_NAMES[k]} at t={t}")


def test_sim_bad_rate_marked_invalid(tmp_path):
    factors = sim_factors()
    factors["Ks"]["B"][1, 3, 0] = 0.0
    factors["Kd"]["B"][4, 0, 2] = -1.0
    factors["Sigma"]["C"][0, 0, 0] = np.nan
    root = write_sample(tmp_path / PREFIX, sim=True, factors=factors)
    model = read_cave_sample(root).model
    assert not model.valid[1, 3, 3]
    assert not model.valid[4, 0, 2]
    assert not model.valid[0, 0, 4]
    assert model.valid.sum() == model.valid.size - 3
    assert model.R[1, 3, 3] == 1.0 and model.O[1, 3, 3] == 0.0
    assert np.all(model.R > 0)
    counts = model.metadata["invalid_pixels"]
    assert counts == {"Kd.R": 0, "Kd.G": 0, "Kd.B": 1, "Ks": 1, "sigma": 1}


def test_sim_missing_file(tmp_path):
    root = write_sample(tmp_path / PREFIX, sim=True)
    missing = root / "SIM" / f"{PREFIX}-staf-Sigma-C.exr"
    missing.unlink()
    with pytest.raises(InputError, match=re.escape(missing.name)):
        read_cave_sample(root)


def test_sim_phi_bad_coefficient_count(tmp_path):
    root = write_sample(tmp_path / PREFIX, sim=True)
    phi = root / "SIM" / f"{PREFIX}-staf-Ks-phi.txt"
    phi.write_text("pphi_Ks: 1 2 3 4 5 6 7\npphi_S: 1 2 3\n")
    with pytest.raises(InputError, match=re.escape(phi.name)) as err:
        read_cave_sample(root)
    assert "line 2" in str(err.value)


def test_sim_phi_missing_line(tmp_path):
    root = write_sample(tmp_path / PREFIX, sim=True)
    phi = root / "SIM" / f"{PREFIX}-staf-Kd-phi.txt"
    phi.write_text("pphi_r: 1 2 3 4 5 6 7\npphi_g: 1 2 3 4 5 6 7\n")
    with pytest.raises(InputError, match=re.escape(phi.name)) as err:
        read_cave_sample(root)
    assert "pphi_b" in str(err.value)


# ---------------------------------------------------------------------- errors
def test_missing_frame_file(tmp_path):
    root = write_sample(tmp_path / PREFIX)
    gone = ts_file(root, 2, "Ks")
    gone.unlink()
    with pytest.raises(InputError, match=re.escape(gone.name)) as err:
        read_cave_sample(root)
    assert "frame 02" in str(err.value)
    assert "\n" not in str(err.value)


def test_size_mismatch_with_info(tmp_path):
    root = write_sample(tmp_path / PREFIX, info_size=(W, H))
    with pytest.raises(InputError, match=re.escape(ts_file(root, 1, "Kd").name)) as err:
        read_cave_sample(root)
    assert "frame 01" in str(err.value)
    assert f"{PREFIX}-info.txt" in str(err.value)


def test_frame_count_differs_from_time_lines(tmp_path):
    root = write_sample(tmp_path / PREFIX, clock=[*CLOCK, "14:00:00"])
    with pytest.raises(InputError, match=re.escape(f"{PREFIX}-time.txt")) as err:
        read_cave_sample(root)
    assert "4 time lines" in str(err.value)


def test_malformed_time_line(tmp_path):
    root = write_sample(tmp_path / PREFIX)
    (root / f"{PREFIX}-time.txt").write_text("1:10:00:00\n2:11:xx:00\n3:13:00:00\n")
    with pytest.raises(InputError, match=re.escape(f"{PREFIX}-time.txt")) as err:
        read_cave_sample(root)
    assert "line 2" in str(err.value)


def test_all_times_equal(tmp_path):
    root = write_sample(tmp_path / PREFIX, clock=["10:00:00"] * 3)
    with pytest.raises(InputError, match=re.escape(f"{PREFIX}-time.txt")):
        read_cave_sample(root)


def test_missing_info_file(tmp_path):
    root = write_sample(tmp_path / PREFIX)
    (root / f"{PREFIX}-info.txt").unlink()
    with pytest.raises(InputError, match=re.escape("info.txt")):
        read_cave_sample(root)


def test_info_without_size(tmp_path):
    root = write_sample(tmp_path / PREFIX)
    info = root / f"{PREFIX}-info.txt"
    info.write_text(f"Sample {PREFIX}-test\n")
    with pytest.raises(InputError, match=re.escape(info.name)):
        read_cave_sample(root)


def test_missing_time_file(tmp_path):
    root = write_sample(tmp_path / PREFIX)
    (root / f"{PREFIX}-time.txt").unlink()
    with pytest.raises(InputError, match=re.escape(f"{PREFIX}-time.txt")):
        read_cave_sample(root)
