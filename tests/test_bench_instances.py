"""benchmarks/bench_instances.py --smoke: the thousand-props benchmark runs.

The 6 x 6 asset published, scattered 20 times (and once) over 3 frames, rendered at
256 x 144 in Mitsuba and Storm by ``staf render``; the colour of 20 instances' texels
against ``staf eval`` at their own t', the painted offset ramp, and ``staf trim
--scene`` of the retimed shot: every section written and printed, its figures finite.
"""

import json
import math

from PIL import Image

RENDERERS = ("mitsuba", "storm")


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def _positive(value) -> bool:
    return _finite(value) and value > 0


def test_the_instances_benchmark_runs_in_its_smoke_mode(benchmark_smoke, tmp_path):
    done = benchmark_smoke("bench_instances.py", 300)
    result = json.loads((tmp_path / "bench_instances.json").read_text())
    assert result["smoke"] is True
    assert (result["count"], result["frames"], result["resolution"]) == (20, 3, [256, 144])
    assert (result["texels"], result["spp"]) == ([6, 6], 16)  # the full run's asset and spp

    assert set(result["renders"]) == {f"{n}/{r}" for n in ("props", "one") for r in RENDERERS}
    for name, render in result["renders"].items():
        assert render["renderer"].startswith(name.split("/")[1]), name
        for key in ("command_s", "first_frame_s", "frame_s_median", "peak_rss_mb"):
            assert _positive(render[key]), (name, key)
        assert 0 < render["covered"] < 1, name
    assert result["renders"]["props/storm"]["children_peak_rss_mb"] > 0  # Storm's worker
    assert all(_positive(result[f"read_scene_s_{n}"]) for n in ("props", "one"))
    for renderer in RENDERERS:
        cost = result[f"instancing_cost_{renderer}"]
        assert _positive(cost["per_frame"]) and _positive(cost["per_shaded_pixel"])

    colours = result["colours"]
    assert len(set(colours["instances"])) == 20  # every checked instance, as the full run
    assert colours["samples"] == 20 * 3
    assert colours["pixels_per_texel"] > 3  # a texel seen on its own, as in the full run
    for renderer in RENDERERS:
        c = colours[renderer]
        assert all(_finite(c[k]) and c[k] >= 0 for k in ("max", "mean", "p95")), renderer
        assert c["mean"] <= c["p95"] <= c["max"]
        assert 0 <= c["within_1pct"] <= 1 and 0 <= c["at_plain_t_beyond_1pct"] <= 1
        # Loose (the smoke's figures are not the README's): a renderer that ignored the
        # instances' primvars would show the plain t, beyond 1% nearly everywhere.
        assert c["within_1pct"] >= 0.9 and c["max"] < 0.05, (renderer, c)

    ramp = result["ramp"]
    assert ramp["texels"] == [6, 6] and ramp["pixels_per_texel"] == 4
    for renderer in RENDERERS:
        r = ramp[renderer]
        assert all(_finite(r[k]) and r[k] >= 0 for k in ("mean", "p95", "max")), renderer
        assert r["mean"] <= r["max"] and r["mean"] < 0.02, (renderer, r)

    trim = result["trim"]
    low, high = trim["t_effective"]
    assert low < high
    kept = trim["time_range_kept"]
    assert kept[0] <= low + 1e-3 and kept[1] >= high - 1e-3  # it keeps every instance's t'
    assert 0 < trim["samples_kept"]["Kd.R"] <= trim["samples"]["Kd.R"]
    assert all(_positive(b) for b in trim["bytes"].values())
    assert _positive(trim["trim_seconds"])
    for renderer in RENDERERS:
        assert trim[renderer]["frames"] == 3  # first, middle and last
        assert 0 <= trim[renderer]["max_difference_of_peak"] < 1e-2, renderer

    with Image.open(tmp_path / "contact_sheet.png") as sheet:
        assert sheet.size[0] == 3 * 480  # three distinct frames of five picks, 480 wide
    with Image.open(tmp_path / "animation.gif") as gif:
        assert gif.n_frames == 3
    table = (tmp_path / "bench_instances.md").read_text()
    for line in ("smoke: 20 instances", "props mitsuba:", "props   storm:", "  one mitsuba:",
                 "  one   storm:", "mitsuba: 20 instances / one prop:",
                 "storm: 20 instances / one prop:", "mitsuba: 60 (instance, frame) texels",
                 "storm: 60 (instance, frame) texels", "mitsuba: ramp board",
                 "storm: ramp board", "trim of the shot over t in [0.4, 0.5]"):
        assert line in table, line
        assert line in done.stdout, line
    assert "bench_instances.md" in done.stdout
