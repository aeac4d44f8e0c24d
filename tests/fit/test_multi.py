"""Several temporal curves with a per-pixel assignment (issue 8, item 6)."""

import numpy as np
import pytest

from pipeline.core.staf import StafModel
from pipeline.core.synthetic import render_tsv, step_and_bump_truth, synthesize, two_process_truth
from pipeline.fit import fit_staf
from pipeline.fit.multi import fit_staf_curves


def _error(model, sample):
    """RMS error against the clean truth, over the noise, all parameters pooled."""
    pred = model.evaluate_frames(sample.tsv.time.times)
    e = np.sqrt(((pred - sample.clean) ** 2).reshape(-1, 5).mean(0)) / sample.noise_sigma
    return float(np.sqrt(np.mean(e**2)))


def test_two_curve_sets_at_least_halve_the_error_on_a_two_process_sample():
    truth = step_and_bump_truth()
    sample = render_tsv(truth, np.linspace(0, 1, 24), noise=0.01, seed=1)
    one, _ = fit_staf(sample.tsv)
    two, report = fit_staf_curves(sample.tsv, "auto")
    assert report["curves"] == 2 and two.n_curves == 2
    assert _error(two, sample) <= 0.5 * _error(one, sample)
    agree = (two.labels == truth.labels).mean()
    assert max(agree, 1 - agree) > 0.97  # the core is found (up to which set is which)


def test_a_one_process_sample_keeps_one_curve_set():
    sample = synthesize("drying", (32, 32), 20, noise=0.01, seed=4)
    model, report = fit_staf_curves(sample.tsv, "auto")
    assert report["curves"] == 1 and model.n_curves == 1 and model.labels is None
    assert "explains the data" in report["reason"] or "cuts RMS/noise only" in report["reason"]


def test_a_family_pair_also_separates():
    """The synthetic rusting flesh with a drying core: the second set still pays."""
    truth = two_process_truth((40, 40), outer="rusting", inner="drying", seed=2)
    sample = render_tsv(truth, np.linspace(0, 1, 20), noise=0.01, seed=3)
    one, _ = fit_staf(sample.tsv)
    two, _report = fit_staf_curves(sample.tsv, 2)
    assert two.n_curves == 2
    # 0.60 of the single set's error: since phi's end slopes are pulled flat (issue 36)
    # the single set fits this pair 21% better than it did (0.84 against 1.07 of the
    # noise), the two sets as well as before (0.51 against 0.50).
    assert _error(two, sample) < 0.65 * _error(one, sample)


def test_multi_curve_models_round_trip_and_evaluate_per_label(tmp_path):
    truth = step_and_bump_truth((8, 10))
    truth.write(tmp_path / "m")
    back = StafModel.read(tmp_path / "m")
    assert back.n_curves == 2
    np.testing.assert_array_equal(back.labels, truth.labels)
    for t in (-0.2, 0.5, 1.3):
        np.testing.assert_allclose(back.evaluate(t), truth.evaluate(t), atol=1e-6)
    # The core pixel follows the bump: up then down again.
    y, x = 4, 5
    assert truth.labels[y, x] == 1
    series = [truth.evaluate(t)[y, x, 0] for t in (0.0, 0.5, 1.0)]
    assert series[1] > series[0] and series[1] > series[2]
    normalized = truth.normalized()
    for t in (0.1, 0.9):
        np.testing.assert_allclose(normalized.evaluate(t), truth.evaluate(t), atol=1e-5)


def test_bad_labels_are_refused():
    truth = step_and_bump_truth((4, 4))
    from pipeline.core.errors import InputError

    with pytest.raises(InputError, match="curve label 3"):
        StafModel(truth.A, truth.D, truth.R, truth.O, truth.phi, truth.time,
                  labels=np.full((4, 4), 3), extra_phi=truth.extra_phi)
    with pytest.raises(InputError, match="curves must be"):
        fit_staf_curves(None, 0)


def test_fit_staf_command_line_with_curves(tmp_path):
    import json
    import subprocess
    import sys

    truth = step_and_bump_truth((24, 24))
    sample = render_tsv(truth, np.linspace(0, 1, 16), noise=0.01, seed=2)
    sample.tsv.write(tmp_path / "tsv")
    done = subprocess.run([sys.executable, "-m", "pipeline", "fit", "staf", tmp_path / "tsv",
                           "--out", tmp_path / "model", "--curves", "auto", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["curves"]["curves"] == 2
    assert StafModel.read(tmp_path / "model").n_curves == 2
    bad = subprocess.run([sys.executable, "-m", "pipeline", "fit", "staf", tmp_path / "tsv",
                          "--out", tmp_path / "x", "--curves", "many"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 1 and "--curves" in bad.stderr


def test_auto_finds_three_processes_past_a_two_set_fit_that_pays_little():
    """A third process (a fall) on a strip: two sets help little, three explain it."""
    from pipeline.core.phi import PhiCurve

    t = step_and_bump_truth((32, 32))
    labels = t.labels.copy()
    labels[:, :8] = 2
    fall = PhiCurve.from_function(lambda s: 1 - np.clip(s, 0, 1) ** 3, (-0.2, 1.3), 128)
    truth = StafModel(t.A, t.D, t.R, t.O, t.phi, t.time, labels=labels,
                      extra_phi=(t.extra_phi[0], (fall,) * 5))
    sample = render_tsv(truth, np.linspace(0, 1, 24), noise=0.01, seed=1)
    model, report = fit_staf_curves(sample.tsv, "auto")
    assert model.n_curves == 3 and report["curves"] == 3
    assert report["tried"]["2"]["rms_over_noise"] > 2 * report["tried"]["3"]["rms_over_noise"]
    assert _error(model, sample) < 1.0  # within the noise of the truth
