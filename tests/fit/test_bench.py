"""The fit benchmark: the quick sweep writes its three outputs; the LM baseline is correct."""

import json
import math

import numpy as np
import pytest

from pipeline.core.phi import PhiCurve
from pipeline.fit.bench import (
    SWEEP_KNOBS,
    eq6_predict,
    lm_baseline,
    pooled_rms,
    run_fit_sweep,
    squared_errors,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _sigmoid_phi():
    return PhiCurve.from_function(lambda s: 1.0 / (1.0 + np.exp(-(s - 0.45) / 0.09)),
                                  (-0.3, 1.4), 512)


def test_quick_sweep_writes_json_markdown_and_png(tmp_path):
    calls = []
    result = run_fit_sweep(tmp_path, quick=True, progress=lambda *a: calls.append(a))
    for name in ("fit_sweep.json", "fit_sweep.md", "fit_sweep.png"):
        assert (tmp_path / name).is_file(), name
    written = json.loads((tmp_path / "fit_sweep.json").read_text())
    assert written == json.loads(json.dumps(result))
    assert (tmp_path / "fit_sweep.png").read_bytes()[:8] == PNG_MAGIC

    rows = written["rows"]
    fits = [r for r in rows if r["knob"] != "baseline"]
    assert {r["knob"] for r in fits} == set(SWEEP_KNOBS)
    for knob in SWEEP_KNOBS:
        assert len([r for r in fits if r["knob"] == knob]) >= 2
        assert sum(r["is_default"] for r in fits if r["knob"] == knob) == 1
    for r in rows:
        assert r["wall_s"] > 0, r
        assert math.isfinite(r["rms"]) and r["rms"] > 0, r
        assert math.isfinite(r["rms_clean"]), r

    baseline = [r for r in rows if r["knob"] == "baseline"]
    assert len(baseline) == 1
    b = baseline[0]
    assert b == written["baseline"]
    assert b["pixels"] > 0 and 0 < b["measured_s"] < b["wall_s"]
    assert math.isfinite(b["project_rms_same_pixels"])
    markdown = (tmp_path / "fit_sweep.md").read_text()
    assert "| knob |" in markdown and "baseline" in markdown
    assert calls and calls[-1][1] == calls[-1][2]


@pytest.mark.parametrize("start", ["paper", "linear"])
def test_lm_baseline_recovers_a_noise_free_pixel(start):
    phi = _sigmoid_phi()
    times = np.linspace(0.0, 1.0, 30)
    truth = np.array([[1.3, 0.9], [-0.2, 0.05], [1.15, 0.9], [0.08, -0.05]])  # A, D, R, O rows
    values = eq6_predict(times, phi, *truth)
    weights = np.ones_like(values)
    res = lm_baseline(times, values, weights, phi, start=start)
    got = np.stack([res.A, res.D, res.R, res.O])
    np.testing.assert_allclose(got, truth, atol=1e-5)
    assert np.all(res.success)
    assert np.all(res.cost < 1e-16)
    assert np.all(res.n_obs == times.size)
    assert res.wall_s > 0
    err = squared_errors(times, phi, res.A, res.D, res.R, res.O, values, weights, values)
    assert pooled_rms([err]) < 1e-8 and pooled_rms([err], "sse_clean") < 1e-8


def test_lm_baseline_ignores_zero_weight_frames():
    phi = _sigmoid_phi()
    times = np.linspace(0.0, 1.0, 20)
    values = eq6_predict(times, phi, [0.7], [0.1], [1.0], [0.02])
    weights = np.ones_like(values)
    weights[0, ::4] = 0.0
    values[0, ::4] = np.nan
    res = lm_baseline(times, values, weights, phi)
    np.testing.assert_allclose([res.A[0], res.D[0], res.R[0], res.O[0]], [0.7, 0.1, 1.0, 0.02],
                               atol=1e-5)
    assert res.n_obs[0] == 15


def test_lm_baseline_rejects_too_few_frames():
    phi = _sigmoid_phi()
    with pytest.raises(ValueError, match="at least 4 frames"):
        lm_baseline(np.linspace(0, 1, 3), np.zeros((1, 3)), np.ones((1, 3)), phi)
