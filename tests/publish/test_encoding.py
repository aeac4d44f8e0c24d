"""Texture encodings chosen by measured error, the texture gauge, and versions that
share unchanged textures (issue 20, lean assets)."""

import dataclasses
import json
import os

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.synthetic import make_truth, step_and_bump_truth
from pipeline.publish.asset import publish, verify
from pipeline.publish.encoding import (
    ERROR_BUDGET,
    TIMES,
    choose_encodings,
    encoding_bound,
    round_mantissa,
    stored_factors,
)


def test_round_mantissa_is_half_or_a_float_with_the_low_bits_zero():
    values = np.random.default_rng(0).normal(0, 10, 10_000).astype(np.float32)
    np.testing.assert_array_equal(round_mantissa(values, 10),
                                  values.astype(np.float16).astype(np.float32))
    for bits in (11, 16, 22):
        rounded = round_mantissa(values, bits)
        assert not (rounded.view(np.uint32) & np.uint32((1 << (23 - bits)) - 1)).any()
        # Round to nearest: at most half a step of the kept bits, relative.
        assert (np.abs(rounded - values) <= np.abs(values) * 2.0 ** -(bits + 1)).all()
    np.testing.assert_array_equal(round_mantissa(values, 23), values)
    for bits in (4, 8):  # half with the low mantissa bits zero
        rounded = round_mantissa(values, bits)
        np.testing.assert_array_equal(rounded, rounded.astype(np.float16).astype(np.float32))
        low = np.uint16((1 << (10 - bits)) - 1)
        assert not (rounded.astype(np.float16).view(np.uint16) & low).any()
        normal = np.abs(values) > 2.0**-14
        assert (np.abs(rounded - values)[normal]
                <= np.abs(values[normal]) * 2.0 ** -(bits + 1)).all()
    edge = np.array([np.inf, -np.inf, np.nan, 0.0, 1e30], np.float32)
    out = round_mantissa(edge, 12)
    assert np.isinf(out[:2]).all() and np.isnan(out[2]) and out[3] == 0
    assert out[4] == pytest.approx(1e30, rel=2.0**-12)
    assert np.isinf(round_mantissa(np.float32([7e4]), 10)).all()  # past half's range
    with pytest.raises(ValueError, match="mantissa bits"):
        round_mantissa(values, 24)
    with pytest.raises(ValueError, match="mantissa bits"):
        round_mantissa(values, 0)


#: How far the module's float32 evaluation and StafModel's float64 one may differ, as a
#: fraction of a parameter's range: float32 rounding of values a few times the range.
FLOAT32_ROUNDING = 2e-6


def _measured(model, encodings):
    """The model evaluated from its stored factors (``{group: {factor: Encoding}}``,
    missing ones exact), against the exact one, as a fraction of each parameter's
    range over TIMES (independent of the module's own evaluation: StafModel.evaluate)."""
    exact = model.evaluate_frames(TIMES)
    back = dataclasses.replace(model, **stored_factors(model, encodings)).evaluate_frames(TIMES)
    return np.abs(back - exact).max(axis=(0, 1, 2)) / np.ptp(exact, axis=(0, 1, 2))


@pytest.mark.parametrize("process", ["rusting", "drying", "charring"])
def test_encodings_keep_every_texture_within_the_budget(process):
    model = make_truth(process, (24, 20), seed=3).texture_gauge()
    encodings, error, _ = choose_encodings(model, lossy=False)
    from pipeline.core.params import PARAMETER_GROUPS

    for group, ks in PARAMETER_GROUPS.items():
        for factor, encoding in encodings[group].items():
            alone = _measured(model, {group: {factor: encoding}})[list(ks)].max()
            assert alone <= ERROR_BUDGET + FLOAT32_ROUNDING
            np.testing.assert_allclose(encoding.max_error, alone, rtol=0, atol=FLOAT32_ROUNDING)
            if encoding.pixel_type == "float":  # the cheapest that keeps the budget
                half = dataclasses.replace(encoding, pixel_type="half", mantissa_bits=10)
                assert _measured(model, {group: {factor: half}})[list(ks)].max() > \
                    ERROR_BUDGET
                fewer = dataclasses.replace(encoding, mantissa_bits=encoding.mantissa_bits - 1)
                assert encoding.mantissa_bits == 11 or \
                    _measured(model, {group: {factor: fewer}})[list(ks)].max() > ERROR_BUDGET
    chosen = [e for group in encodings.values() for e in group.values()]
    assert sum(e.pixel_type == "half" for e in chosen) >= len(chosen) // 2
    measured = _measured(model, encodings)
    np.testing.assert_allclose(list(error.values()), measured, rtol=0, atol=FLOAT32_ROUNDING)
    assert 0 < measured.max() <= 4 * ERROR_BUDGET


def test_a_tight_budget_keeps_floats_with_enough_bits():
    model = make_truth("rusting", (16, 16), seed=2).texture_gauge()
    encodings, _, _ = choose_encodings(model, budget=1e-6, lossy=False)
    chosen = [e for group in encodings.values() for e in group.values()]
    assert {e.pixel_type for e in chosen} == {"float"}
    assert all(e.max_error <= 1e-6 for e in chosen)
    assert 10 < min(e.mantissa_bits for e in chosen) and \
        max(e.mantissa_bits for e in chosen) <= 23
    measured = _measured(model, encodings)
    assert measured.max() <= 4e-6
    with pytest.raises(ValueError, match="positive"):
        choose_encodings(model, budget=0)


def test_hdr_and_constant_factors_stay_float():
    """A past half's largest value (HDR) and a constant parameter (range 0: only the
    exact value keeps it) are stored as float; the rest still as half."""
    truth = make_truth("drying", (12, 12), seed=4)
    A, D = np.array(truth.A), np.array(truth.D)
    A[..., 0] *= 1e7  # Kd.R's amplitude past half's range: an HDR emitter-like map
    D[..., 4], A[..., 4] = 0.3, 0.0  # sigma constant (0.3 is no half value)
    model = dataclasses.replace(truth, A=A, D=D).texture_gauge()
    assert np.abs(model.A[..., 0]).max() > np.finfo(np.float16).max
    encodings, error, _ = choose_encodings(model)
    assert encodings["Kd"]["A"].pixel_type == "float"
    assert encodings["sigma"]["D"].mantissa_bits == 23 and error["sigma"] == 0
    assert encodings["Ks"]["A"].pixel_type == "half"
    assert np.isfinite(list(error.values())).all()


@pytest.mark.parametrize("make", [lambda: make_truth("rusting", (10, 12), seed=7),
                                  lambda: step_and_bump_truth((8, 10))])
def test_the_texture_gauge_keeps_every_prediction_and_is_its_own_gauge(make):
    model = make()
    gauged = model.texture_gauge()
    for t in (-2.0, 0.0, 0.37, 1.0, 3.0):
        expected = model.evaluate(t, clamp=False)
        np.testing.assert_allclose(gauged.evaluate(t, clamp=False), expected, rtol=0,
                                   atol=8 * np.finfo(np.float32).eps * np.abs(expected).max())
    for curves in gauged.curve_sets:
        for curve in curves:
            assert curve.samples.min() >= 0 and curve.samples.max() <= 1
    top = gauged.R.max(axis=(0, 1))
    assert (top == 2.0 ** np.ceil(np.log2(top)) * np.float32(1 - 2.0**-11)).all()
    again = gauged.texture_gauge()
    for f in "ADRO":
        np.testing.assert_array_equal(getattr(again, f), getattr(gauged, f))


@pytest.mark.parametrize("make", [lambda: make_truth("rusting", (10, 12), seed=7),
                                  lambda: step_and_bump_truth((8, 10))])
def test_the_texture_gauge_in_bands_of_rows_is_the_gauge_of_the_whole(make, monkeypatch):
    """A 4K model's gauge works a band of rows at a time (memory): the same maps, bit for
    bit, whatever the bands (here three rows a band, the last one shorter)."""
    import pipeline.core.staf as staf

    model = make()
    whole = model.texture_gauge()
    monkeypatch.setattr(staf, "BAND_TEXELS", 3 * model.shape[1] + 1)
    assert len(staf._row_bands(model.shape)) == -(-model.shape[0] // 3)
    banded = model.texture_gauge()
    for f in "ADRO":
        np.testing.assert_array_equal(getattr(banded, f), getattr(whole, f), err_msg=f)


def test_encoding_bound_holds_outside_the_window():
    model = make_truth("charring", (12, 12), seed=5)
    gauged = model.texture_gauge()
    encodings, _, _ = choose_encodings(gauged, lossy=False)
    back = dataclasses.replace(gauged, **stored_factors(gauged, encodings))
    for t in (-1.5, 0.5, 2.5):
        difference = np.abs(back.evaluate(t) - model.evaluate(t)).max(axis=(0, 1))
        assert (difference <= encoding_bound(model, t) + 1e-6).all()
    assert (encoding_bound(model, 2.5) == 2 * encoding_bound(model, 1.25)).all()


@pytest.fixture
def model_dirs(tmp_path):
    """Two models that differ only in Kd's amplitude map."""
    truth = make_truth("rusting", (16, 20), seed=9)
    truth.write(tmp_path / "model")
    A = np.array(truth.A)
    A[..., :3] *= 1.1
    dataclasses.replace(truth, A=A).write(tmp_path / "edited")
    return tmp_path / "model", tmp_path / "edited"


def test_a_new_version_links_the_textures_it_shares_and_none_can_change(model_dirs,
                                                                        tmp_path, flip_byte):
    model, edited = model_dirs
    root = tmp_path / "assets"
    v1 = publish(model, "wall", root).parent
    v2 = publish(model, "wall", root).parent  # the same model again: everything shared
    v3 = publish(edited, "wall", root).parent  # Kd's amplitude edited
    textures = sorted(p.name for p in (v1 / "textures").iterdir())
    for name in textures:
        assert os.path.samefile(v1 / "textures" / name, v2 / "textures" / name)
    shared = json.loads((v3 / "report.json").read_text())["encoding"]["shared"]
    # Kd's maps all change (the texture gauge moves A into D too), its curve does not;
    # Ks and sigma are untouched. The preview's maps all change: its diffuse colour is Kd,
    # its roughness and specular depend on Ks / Kd.
    assert not {"Kd_A.exr", "Kd_D.exr"} & shared.keys()
    assert not {n for n in textures if n.startswith("preview_")} & shared.keys()
    assert {n for n in textures if not n.startswith(("Kd_", "preview_"))} | \
        {"Kd_phi.exr"} <= shared.keys()
    assert all(shared[n].startswith(("v001/", "v002/")) for n in shared)
    report = json.loads((v2 / "report.json").read_text())
    assert report["bytes_shared"] == sum((v2 / "textures" / n).stat().st_size
                                         for n in textures)
    # Read-only, every file of every version; a removed version leaves the others whole.
    assert not any(p.stat().st_mode & 0o222 for v in (v1, v2, v3) for p in v.rglob("*")
                   if p.is_file())
    import shutil

    shutil.rmtree(v1)
    assert verify(v2) and verify(v3)
    # A damaged earlier texture is not shared: the new version keeps its own copy.
    flip_byte(v2 / "textures" / "Ks_A.exr")
    # What read-only guards against: a shared file written in place changes in every
    # version that holds it (v003 linked the same file).
    assert os.path.samefile(v2 / "textures" / "Ks_A.exr", v3 / "textures" / "Ks_A.exr")
    with pytest.raises(InputError, match="checksum differs"):
        verify(v3)
    v4 = publish(model, "wall", root).parent
    shared = json.loads((v4 / "report.json").read_text())["encoding"]["shared"]
    assert "Ks_A.exr" not in shared and "Ks_D.exr" in shared
    assert verify(v4)


@pytest.fixture(scope="module")
def rusting_128(tmp_path_factory):
    """A 128^2 rusting model: large enough that lossy encodings save bytes (a smaller map's
    textures are mostly their header page)."""
    folder = tmp_path_factory.mktemp("lossy") / "model"
    make_truth("rusting", (128, 128), seed=3).write(folder)
    return folder


def _display_error_of_asset(model_dir, version_dir):
    """The published textures, as read back, against the exact model: rendered display
    error (steps) of every texel at the display times (independent of the sample)."""
    from pipeline.core.shading.usd_material import read_asset
    from pipeline.core.staf import StafModel
    from pipeline.publish.display_error import display_error
    from pipeline.publish.encoding import DISPLAY_TIMES

    exact = StafModel.read(model_dir).evaluate_frames(DISPLAY_TIMES)
    stored = read_asset(version_dir / f"{version_dir.parent.name}.usda").evaluate_frames(
        DISPLAY_TIMES)
    return display_error(exact, stored)


def test_lossy_encodings_keep_the_image_within_the_display_budget(rusting_128, tmp_path):
    """Published with the default display budget, the asset takes lossy encodings (fewer
    half mantissa bits, DWAB) and is smaller than the lossless one, while every texel
    of it, read back from the files and rendered, stays within the budget at the 99.9th
    percentile: the sample the choice measured on is the whole 128^2 map, so the report's
    figure is the asset's own."""
    from pipeline.publish.display_error import summary
    from pipeline.publish.encoding import DISPLAY_BUDGET

    lossy = publish(rusting_128, "rust", tmp_path / "a").parent
    lossless = publish(rusting_128, "rust", tmp_path / "b", lossy=False).parent
    report = json.loads((lossy / "report.json").read_text())["encoding"]
    chosen = report["textures"]
    assert any(e["compression"].startswith("dwab") for e in chosen.values())
    assert any(e["pixel_type"] == "half" and e["mantissa_bits"] < 10 for e in chosen.values())
    plain = json.loads((lossless / "report.json").read_text())["encoding"]["textures"]
    assert all(e["compression"] == "zip" and e["mantissa_bits"] >= 10 for e in plain.values())
    assert sum(e["bytes"] for e in chosen.values()) < \
        0.9 * sum(e["bytes"] for e in plain.values())
    display = report["display_error"]
    assert display["budget"] == DISPLAY_BUDGET and display["texels"] == 128 * 128
    measured = summary(_display_error_of_asset(rusting_128, lossy))
    assert measured["p99.9"] <= DISPLAY_BUDGET
    np.testing.assert_allclose(measured["p99.9"], display["p99.9"], rtol=0.05)
    assert summary(_display_error_of_asset(rusting_128, lossless))["p99.9"] < \
        measured["p99.9"]
    # Each texture's trials are recorded, the chosen one marked, errors growing along
    # each ladder.
    for stem, trials in display["trials"].items():
        assert sum(chosen for *_, chosen in trials) == 1, stem
        names = [t[0] for t in trials]
        assert report["textures"][f"{stem}.exr"]["compression"] in " ".join(names)


def test_a_tighter_display_budget_costs_bytes_and_holds(rusting_128, tmp_path):
    from pipeline.publish.display_error import summary

    tight = publish(rusting_128, "rust", tmp_path / "a", display_budget=0.1).parent
    loose = publish(rusting_128, "rust", tmp_path / "b", display_budget=2.0).parent

    def size(v):
        return sum(e["bytes"] for e in json.loads((v / "report.json").read_text())
                   ["encoding"]["textures"].values())

    assert size(tight) > size(loose)
    for version, budget in ((tight, 0.1), (loose, 2.0)):
        assert summary(_display_error_of_asset(rusting_128, version))["p99.9"] <= budget
    with pytest.raises(InputError, match="display-budget"):
        publish(rusting_128, "rust", tmp_path / "c", display_budget=0)
    model = make_truth("rusting", (8, 8), seed=1)
    with pytest.raises(ValueError, match="display budget"):
        choose_encodings(model, display_budget=-1)


def test_a_budget_half_floats_cannot_keep_stores_floats_with_more_bits():
    """Below what rounding to half costs in the image, the lossless choice itself is over
    the budget: the shares halve until the textures that show it keep every bit."""
    model = make_truth("rusting", (64, 64), seed=3).texture_gauge()
    _, _, loose = choose_encodings(model, lossy=False)
    assert loose["p99.9"] > 0.004  # what half floats cost here
    encodings, _, tight = choose_encodings(model, display_budget=0.004)
    assert tight["p99.9"] <= 0.004 and tight["share"] <= 0.002
    chosen = [e for group in encodings.values() for e in group.values()]
    assert any(e.mantissa_bits == 23 for e in chosen)
    assert not any(e.lossy for e in chosen)
