"""benchmarks/bench_studio.py --smoke: every stage of the studio-resolution benchmark
(issue 39) on a tiny rusting sample and one synthesized size, each a measured process,
with the Storm contact sheet and the 1:1 crop."""

import json

import numpy as np

STAGES = ("publish", "verify", "trim", "package", "eval", "storm", "mitsuba", "page",
          "page_load")


def test_the_studio_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_studio.py", 600)
    result = json.loads((tmp_path / "bench_studio.json").read_text())
    assert result["smoke"] and result["processes"] == ["rusting"]
    assert result["sizes"] == [48, 96] and result["frames"] == 6
    assert result["failures"] == []
    assert result["limits"]["peak_rss_mib"] == 4096
    for step in ("synth", "fit"):
        assert result["samples"]["rusting"][step]["ok"]
    rows = result["rows"]
    assert [(r["process"], r["size"]) for r in rows] == [("rusting", 48), ("rusting", 96)]
    assert rows[0]["stages"]["synthesize"].get("sample")  # the first size is the fit's
    for row in rows:
        stages = STAGES + (("synthesize",) if row["size"] != 48 else ())
        for stage in stages:
            measured = row["stages"][stage]
            assert measured["ok"], (row["size"], stage, measured)
            assert measured["seconds"] > 0 and 50 < measured["peak_rss_mib"] < 4096, measured
        assert row["asset_bytes"] > row["size"] ** 2
        # The shot sees the board 1000 pixels across: a 96^2 asset keeps its maps.
        assert row["trim"]["shape"] == [row["size"]] * 2
        assert row["trim"]["resolution"] is None
        assert row["storm"]["resolution"] == [512, 512]
        assert row["mitsuba"]["spp"] == 64
        assert row["page_load"]["error"] is None and row["page_load"]["load_s"] > 0
        ratios = row["ratios"]
        assert ratios["storm_of_goal"] == row["stages"]["storm"]["seconds"] / 10
        assert ratios["publish_of_goal"] is None  # the goals are set at 4096^2
    sheet = result["contact_sheet"]
    assert sheet["asset"].endswith("rusting_96/v001")
    assert all(s["ok"] for s in sheet["stages"].values()) and len(sheet["stages"]) == 2
    assert np.allclose(sheet["contact_sheet"]["times"], [0, 1 / 3, 2 / 3, 1])
    from PIL import Image

    with Image.open(tmp_path / "storm_contact_sheet.png") as image:
        assert image.size[0] == 4 * 512 and image.size[1] > 512  # side by side, labelled
    with Image.open(tmp_path / "storm_crop_1to1.png") as image:
        crop = np.asarray(image.convert("RGB"), np.float64)
    assert crop.shape == (96, 96, 3)  # the whole 96-texel texture, a texel a pixel
    assert crop.std() > 0 and 5 < crop.mean() < 250  # drawn, neither blank nor clipped
    md = (tmp_path / "bench_studio.md").read_text()
    assert "| rusting | 96^2 |" in md and "page load" in md and "Storm / 10 s" in md
    assert md.strip() in done.stdout
