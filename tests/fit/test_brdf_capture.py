"""Must show: the BRDF fit from a simulated capture against the simulator's truth."""

import numpy as np
import pytest

from pipeline.capture.calibration import calibrate_capture
from pipeline.capture.run import run_capture
from pipeline.core.synthetic import static_sample
from pipeline.fit.brdf_fit import fit_brdf

BLOCK = 5
N = 5 * BLOCK
KS = (0.0, 1.0, 3.0, 10.0, 30.0)        # by block column
SIGMA = (0.03, 0.06, 0.12, 0.25, 0.5)   # by block row


def known_sample():
    """Smooth Kd (RGB) under 5 x 5 blocks of constant (Ks, sigma): every combination of
    Ks in [0, 30] and sigma in [0.03, 0.5]. Blocks, because a measurement averages the
    BRDF over a pixel's footprint: only where it is constant nearby is the truth at a
    texel centre what the cameras saw."""
    y, x = np.mgrid[0:N, 0:N] / (N - 1)
    p = np.empty((N, N, 5))
    p[..., 0] = 0.55 + 0.25 * np.sin(2.0 * x + 1.0 * y)
    p[..., 1] = 0.45 + 0.2 * np.cos(1.5 * y - 0.5 * x)
    p[..., 2] = 0.35 + 0.15 * (x * y)
    rows, cols = np.mgrid[0:N, 0:N] // BLOCK
    p[..., 3] = np.asarray(KS)[cols]
    p[..., 4] = np.asarray(SIGMA)[rows]
    return p


def interior():
    """Texels at least one texel inside their block (and so inside the sample)."""
    r = np.arange(N) % BLOCK
    inner = (r > 0) & (r < BLOCK - 1)
    return inner[:, None] & inner[None, :]


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    out = tmp_path_factory.mktemp("brdf") / "capture"
    truth = known_sample()
    run_capture(out, frames=1, interval_s=60.0, sim="drying", texels=N,
                sample=static_sample(truth))
    calibrate_capture(out)
    tsv, report = fit_brdf(out)
    return tsv, report, truth


def test_kd_within_two_percent(fitted):
    tsv, _, truth = fitted
    ok = tsv.valid[0, ..., 0]
    assert ok[interior()].all() and ok.mean() > 0.95
    rel = np.abs(tsv.values[0, ..., :3] / truth[..., :3] - 1)[ok & interior()]
    assert rel.max() < 0.02


def test_ks_and_sigma_within_ten_percent_where_determined(fitted):
    tsv, _, truth = fitted
    det = tsv.valid[0, ..., 3]
    assert (det == tsv.valid[0, ..., 4]).all()
    inner = interior()
    no_lobe = truth[..., 3] == 0
    assert not det[inner & no_lobe].any()  # Ks = 0: sigma cannot be determined
    # Most blocks with a lobe are determined (not all: a 0.03 rad lobe of Ks 1 is
    # seen by too few light/view pairs).
    assert det[inner & ~no_lobe].mean() > 0.7
    for k in (3, 4):
        sel = det & inner
        rel = np.abs(tsv.values[0, ..., k][sel] / truth[..., k][sel] - 1)
        assert rel.max() < 0.10, k


def test_hdr_lobes_and_grazing_geometry_stay_finite(fitted):
    tsv, report, _ = fitted
    assert np.isfinite(tsv.values[tsv.valid]).all()
    assert report["frames"][0]["median_observations"] > 500


@pytest.fixture(scope="module")
def static_twice(tmp_path_factory):
    """Two frames of a sample that does not change: what differs between them is noise."""
    out = tmp_path_factory.mktemp("brdf-static") / "capture"
    run_capture(out, frames=2, interval_s=60.0, sim="drying", texels=N,
                sample=static_sample(known_sample()))
    calibrate_capture(out)
    return fit_brdf(out)


def test_standard_errors_predict_the_frame_to_frame_scatter(static_twice):
    """The sensor model's standard errors (``stderr.<parameter>``) are the scatter of the
    estimates of a static sample between frames: (p1 - p0)^2 / (se0^2 + se1^2) is
    chi-square(1) per texel, so its mean over the ~600 texels is 1 +- 0.06 (one
    standard error) for Kd. Ks and sigma scatter more than the Gauss-Newton
    covariance says where the lobe model misses what a pixel's footprint saw
    (chi-square per degree of freedom 1.1 to 2 at highlights; measured 1.4-1.7,
    and 1.0 on synthetic observations of the same geometry: tests/fit/test_brdf_fit)."""
    tsv, report = static_twice
    channels = report["frame_channels"]
    for k, name in enumerate(("Kd.R", "Kd.G", "Kd.B", "Ks", "sigma")):
        se = channels[f"stderr.{name}"]
        ok = tsv.valid[..., k].all(0) & np.isfinite(se).all(0)
        assert ok.sum() > 300, name
        diff = tsv.values[1, ..., k] - tsv.values[0, ..., k]
        ratio = float(np.mean(diff[ok] ** 2 / (se[0][ok] ** 2 + se[1][ok] ** 2)))
        assert 0.8 < ratio < (1.25 if k < 3 else 2.2), (name, ratio)
    sigma = tsv.metadata["measurement_noise"]["sigma"]
    for k, name in enumerate(("Kd.R", "Kd.G", "Kd.B", "Ks", "sigma")):
        se = channels[f"stderr.{name}"][tsv.valid[..., k]]
        assert sigma[name] == pytest.approx(np.sqrt(np.mean(se.astype(float) ** 2)), rel=1e-6)


def test_a_frame_estimated_range_by_range_is_the_frame_estimated_whole(fitted, monkeypatch,
                                                                       tmp_path):
    """Estimating a frame a range of texels at a time (its resampled images read back
    from the scratch folder) gives what estimating its observations whole gives, and the
    scratch folder goes when the observations close (or, when its process was killed,
    with the next set-up)."""
    import os
    import tempfile

    from pipeline.fit import brdf_fit

    tsv, report, _ = fitted
    capture = report["frames"][0]["unit"]
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setattr(brdf_fit, "CHUNK_OBSERVATIONS", 64 * 1280)  # 64 texels a range
    # A killed worker's scratch goes with the next set-up; a live process's stays.
    orphan = tmp_path / "staf-brdf-999999999-abc"  # beyond any pid
    alive = tmp_path / f"staf-brdf-{os.getppid()}-def"
    for folder in (orphan, alive):
        (folder / "white").mkdir(parents=True)
    with brdf_fit.CaptureObservations(tsv.metadata["capture"], brdf_fit.BrdfOptions()) as obs:
        assert not orphan.exists() and alive.exists()
        step = brdf_fit.CHUNK_OBSERVATIONS // len(obs.pairs)
        assert len(obs.ranges) == -(-N * N // step) > 1
        values, valid, channels, entry = obs.estimate(capture)
        whole = brdf_fit.estimate_frame(*obs.frame(capture)[:3], obs.geometry(),
                                        brdf_fit.BrdfOptions(), obs.frame(capture)[3])
        assert len(list(tmp_path.glob("staf-brdf-*"))) == 2
    np.testing.assert_array_equal(valid, whole[1])
    np.testing.assert_array_equal(values, whole[0])
    for name, arr in channels.items():
        np.testing.assert_array_equal(arr, whole[2][name])
    assert entry == whole[3]
    np.testing.assert_array_equal(values[valid], tsv.values[0].reshape(-1, 5)[valid])
    assert list(tmp_path.glob("staf-brdf-*")) == [alive]
