import json

import numpy as np
import OpenEXR
import pytest

from pipeline.core.errors import InputError
from pipeline.core.exr import read_exr, write_exr
from pipeline.core.params import PARAMETER_NAMES
from pipeline.core.staf import StafModel
from pipeline.core.times import TimeInfo
from pipeline.core.tsv import TsvBrdf


def test_exr_keeps_top_row_first_and_is_not_transposed(tmp_path):
    img = np.arange(12, dtype=np.float32).reshape(3, 4)  # asymmetric, non-square
    write_exr(tmp_path / "a.exr", {"Y": img})
    with OpenEXR.File(str(tmp_path / "a.exr")) as exr:
        raw = exr.channels()["Y"].pixels
        window = exr.header()["dataWindow"]
    np.testing.assert_array_equal(raw[0], [0, 1, 2, 3])
    assert tuple(window[1]) == (3, 2)  # (xmax, ymax): 4 wide, 3 high
    np.testing.assert_array_equal(read_exr(tmp_path / "a.exr")["Y"], img)


def test_unreadable_exr_names_the_file(tmp_path):
    bad = tmp_path / "broken.exr"
    bad.write_bytes(b"not an exr")
    with pytest.raises(InputError, match=r"broken\.exr"):
        read_exr(bad)


def test_tsv_round_trip_keeps_values_masks_and_times(tmp_path, sample):
    s = sample("rusting", size=12, frames=5)
    tsv = s.tsv
    tsv.values[2, 3, 4, 1] = np.nan
    tsv.valid[2, 3, 4, 1] = False
    tsv.valid[1, 0, 0, 4] = False
    tsv = TsvBrdf(tsv.values, tsv.valid, TimeInfo(tsv.time.times, 3600.0, "2026-01-01T00:00:00"),
                  tsv.metadata)
    tsv.write(tmp_path / "tsv")
    back = TsvBrdf.read(tmp_path / "tsv")
    np.testing.assert_array_equal(back.valid, tsv.valid)
    np.testing.assert_array_equal(back.values[back.valid], tsv.values[tsv.valid])
    assert back.time.duration_s == 3600.0 and back.time.start == "2026-01-01T00:00:00"
    np.testing.assert_array_equal(back.time.times, tsv.time.times)
    assert json.loads((tmp_path / "tsv" / "tsv.json").read_text())["parameters"] == list(
        PARAMETER_NAMES)


def test_model_round_trip_evaluates_identically(tmp_path, sample):
    truth = sample("drying", size=10, frames=4).truth
    truth.write(tmp_path / "m")
    back = StafModel.read(tmp_path / "m")
    for t in (-0.5, 0.0, 0.3, 1.0, 2.0):
        np.testing.assert_array_equal(back.evaluate(t), truth.evaluate(t))


def test_outputs_are_never_overwritten_without_asking(tmp_path, sample):
    s = sample("drying", size=8, frames=3)
    s.tsv.write(tmp_path / "tsv")
    with pytest.raises(InputError, match="not empty"):
        s.tsv.write(tmp_path / "tsv")
    s.tsv.write(tmp_path / "tsv", overwrite=True)
    assert TsvBrdf.read(tmp_path / "tsv").n_frames == 3


def test_failed_write_leaves_nothing_behind(tmp_path, sample, monkeypatch):
    s = sample("drying", size=8, frames=3)
    import pipeline.core.tsv as tsv_module

    calls = []

    def failing_write(path, channels, **kw):
        calls.append(path)
        if len(calls) == 2:
            raise OSError("disk full")
        return write_exr(path, channels, **kw)

    monkeypatch.setattr(tsv_module, "write_exr", failing_write)
    with pytest.raises(OSError):
        s.tsv.write(tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_corrupt_folder_errors_name_the_file(tmp_path, sample):
    s = sample("drying", size=8, frames=3)
    s.tsv.write(tmp_path / "tsv")
    (tmp_path / "tsv" / "frames" / "frame_0001.exr").write_bytes(b"junk")
    with pytest.raises(InputError, match=r"frame_0001\.exr"):
        TsvBrdf.read(tmp_path / "tsv")
    (tmp_path / "tsv" / "times.json").write_text("{")
    with pytest.raises(InputError, match=r"times\.json"):
        TsvBrdf.read(tmp_path / "tsv")


def test_times_normalize_real_clock_and_refuse_a_single_timestamp():
    t = TimeInfo.from_seconds([100.0, 160.0, 160.0, 400.0])
    np.testing.assert_allclose(t.times, [0.0, 0.2, 0.2, 1.0])
    assert t.duration_s == 300.0
    with pytest.raises(InputError, match="share one timestamp"):
        TimeInfo.from_seconds([5.0, 5.0, 5.0])
    with pytest.raises(InputError, match="frame 1"):
        TimeInfo.from_seconds([0.0, np.nan])


def test_model_refuses_non_positive_rate(sample):
    truth = sample("drying", size=6, frames=3).truth
    R = truth.R.copy()
    R[2, 5, 3] = 0.0
    with pytest.raises(InputError, match=r"pixel \(5, 2\) of Ks"):
        StafModel(truth.A, truth.D, R, truth.O, truth.phi, truth.time)
