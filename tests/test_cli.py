"""The ``staf`` command line end to end, through its real entry point."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.cli import main
from pipeline.core.exr import read_exr
from pipeline.core.params import PARAMETER_NAMES
from pipeline.core.staf import StafModel


def run(*args):
    """Run ``python -m pipeline`` as a user would; returns the completed process."""
    return subprocess.run([sys.executable, "-m", "pipeline", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    assert main(["synth", "--process", "rusting", "--size", "24", "--frames", "12",
                 "--out", str(root / "tsv"), "--truth-out", str(root / "truth")]) == 0
    assert main(["fit", "staf", str(root / "tsv"), "--out", str(root / "model"),
                 "--report", str(root / "report.json")]) == 0
    return root


def test_fit_writes_model_and_report(fitted):
    report = json.loads((fitted / "report.json").read_text())
    assert report == json.loads((fitted / "model" / "fit_report.json").read_text())
    assert set(report["parameters"]) == set(PARAMETER_NAMES)
    assert {"prepare", "subset_iteration", "phi_fit", "full_resolution"} <= set(
        report["timings_s"])
    assert StafModel.read(fitted / "model").shape == (24, 24)


def test_a_stack_too_large_to_hold_is_fitted_band_by_band_to_the_same_model(fitted, tmp_path,
                                                                            monkeypatch):
    """The module fit read the 24x24x12 stack whole (it fits in memory); with no memory
    to spare, the same command stages it band by band on disk and fits the same maps,
    leaving no parts behind."""
    import pipeline.fit.tiles as tiles

    seen = []
    real = tiles.fits_in_memory
    monkeypatch.setattr(tiles, "fits_in_memory",
                        lambda header: seen.append(real(header)) or real(header, share=0.0))
    assert main(["fit", "staf", str(fitted / "tsv"), "--out", str(tmp_path / "model")]) == 0
    assert seen == [True]  # it would have fitted in memory
    staged, held = StafModel.read(tmp_path / "model"), StafModel.read(fitted / "model")
    for name in "ADRO":
        np.testing.assert_array_equal(getattr(staged, name), getattr(held, name))
    assert not list(tmp_path.glob(".*.parts"))


@pytest.mark.parametrize("t", [-0.5, 0.0, 0.37, 1.0, 1.8])
def test_eval_writes_the_model_at_a_global_time(fitted, tmp_path, t):
    out = tmp_path / f"eval_{t}.exr"
    assert main(["eval", str(fitted / "model"), "--time", str(t), "--out", str(out)]) == 0
    channels = read_exr(out)
    assert sorted(channels) == sorted(PARAMETER_NAMES)
    model = StafModel.read(fitted / "model")
    expected = model.evaluate(t)
    for k, name in enumerate(PARAMETER_NAMES):
        np.testing.assert_array_equal(channels[name], expected[..., k])
    # p = A phi(clamp_J(R t - O)) + D, spelled out for one pixel and parameter.
    k, y, x = 0, 5, 17
    tp = np.clip(model.R[y, x, k] * t - model.O[y, x, k], *model.phi[k].domain)
    value = model.A[y, x, k] * np.interp(tp, model.phi[k].grid(), model.phi[k].samples) \
        + model.D[y, x, k]
    assert channels["Kd.R"][y, x] == pytest.approx(value, abs=1e-5)


def test_json_summary_is_machine_readable(fitted, tmp_path):
    proc = run("eval", fitted / "model", "--time", 0.5, "--out", tmp_path / "e.exr", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["channels"] == list(PARAMETER_NAMES)


def test_existing_outputs_are_not_overwritten(fitted):
    before = (fitted / "model" / "model.json").read_bytes()
    proc = run("fit", "staf", fitted / "tsv", "--out", fitted / "model")
    assert proc.returncode == 1
    assert proc.stderr.startswith("staf: error: ") and proc.stderr.count("\n") == 1
    assert "--overwrite" in proc.stderr
    assert (fitted / "model" / "model.json").read_bytes() == before


def test_bad_input_gives_one_line_naming_the_file_and_leaves_nothing(tmp_path, fitted):
    bad = tmp_path / "tsv"
    bad.mkdir()
    (bad / "tsv.json").write_text("{ not json")
    proc = run("fit", "staf", bad, "--out", tmp_path / "model")
    assert proc.returncode == 1
    assert "tsv.json" in proc.stderr and proc.stderr.count("\n") == 1
    assert not (tmp_path / "model").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["tsv"]
    proc = run("eval", tmp_path / "nowhere", "--time", 0.5, "--out", tmp_path / "x.exr")
    assert proc.returncode == 1 and "model.json" in proc.stderr
    assert not (tmp_path / "x.exr").exists()


def test_impossible_fit_fails_cleanly(tmp_path):
    from pipeline.core.synthetic import synthesize
    from pipeline.core.tsv import TsvBrdf

    s = synthesize("drying", (8, 8), 5)
    values = s.tsv.values.copy()
    values[..., 3] = np.nan
    TsvBrdf.from_values(values, s.tsv.time).write(tmp_path / "tsv")
    proc = run("fit", "staf", tmp_path / "tsv", "--out", tmp_path / "model")
    assert proc.returncode == 1
    assert "parameter Ks" in proc.stderr
    assert not (tmp_path / "model").exists()


def test_bad_option_values_are_refused(fitted, tmp_path):
    proc = run("fit", "staf", fitted / "tsv", "--out", tmp_path / "m", "--subset", 0)
    assert proc.returncode == 2 and "argument --subset: 0 is outside 1.." in proc.stderr
    proc = run("eval", fitted / "model", "--time", "nan", "--out", tmp_path / "n.exr")
    assert proc.returncode == 2 and "expected a finite number" in proc.stderr
    assert not (tmp_path / "m").exists() and not (tmp_path / "n.exr").exists()


@pytest.mark.parametrize(("args", "message"), [
    # Every count and size is bounded, the bound named, before anything starts (a capture
    # of 1e8 frames grew 150 MB/s before its first unit; SIGTERM took 49 s to act).
    (["capture", "--sim", "drying", "--frames", "100000000", "--interval", "1"],
     "argument --frames: 100000000 is outside 1..100000"),
    (["synth", "--size", "1000000"], "argument --size: 1000000 is outside 1..16384"),
    (["synth", "--frames", "0"], "argument --frames: 0 is outside 1..100000"),
    (["synth", "--seed", "-1"], "argument --seed: -1 is outside 0..4294967295"),
    (["synth", "--noise", "2"], "argument --noise: 2 is outside the range (from 0 to 1)"),
    (["scatter", "asset.usda", "--count", "1e9"], "argument --count: expected an integer, "
                                                    "got '1e9'"),
    (["render", "shot.usda", "--spp", "0"], "argument --spp: 0 is outside 1..65536"),
    (["eval", "m", "--time", "1e308"], "argument --time: 1e+308 is outside the range (from "
                                       "-1e+09 to 1e+09)"),
    (["capture", "--sim", "drying", "--frames", "3", "--interval", "-5"],
     "argument --interval: -5 is outside the range (from 0 to 1e+09)"),
    # No abbreviations: a mistyped --frame started a 131 s render as --frames.
    (["render", "shot.usda", "--frame", "1:2:1"], "unrecognized arguments: --frame"),
])
def test_counts_sizes_and_times_are_bounded_and_options_never_abbreviated(tmp_path, args,
                                                                           message):
    proc = run(*args, "--out", tmp_path / "out")
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert not (tmp_path / "out").exists()


def test_negative_numbers_are_values_and_staf_has_a_version(fitted, tmp_path):
    proc = run("eval", fitted / "model", "--time", "-1e-1", "--out", tmp_path / "early.exr")
    assert proc.returncode == 0, proc.stderr  # was "expected one argument" without "="
    proc = run("eval", fitted / "model", "--time", "1", "--time-offset", "-.25", "--out",
               tmp_path / "shifted.exr")
    assert proc.returncode == 0, proc.stderr
    version = run("--version")
    from importlib.metadata import version as installed

    assert version.returncode == 0 and version.stdout.strip() == \
        f"staf {installed('staf-pipeline')}"


def test_demo_prints_the_stage_table_and_writes_a_picture_and_frames(tmp_path):
    proc = run("demo", "--out", tmp_path / "demo", "--frames", 3, "--texels", 12,
               "--resolution", "48x36")
    assert proc.returncode == 0, proc.stderr
    for stage in ("capture (simulated dome)", "calibrate", "fit brdf", "STAF fit",
                  "median |rel err|", "publish USD asset", "render lookdev frames",
                  "GLSL vs Mitsuba"):
        assert stage in proc.stdout
    assert (tmp_path / "demo" / "staf_fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert StafModel.read(tmp_path / "demo" / "model").shape == (12, 12)
    assert (tmp_path / "demo" / "assets" / "demo_drying" / "v001" / "demo_drying.usda").is_file()
    frames = tmp_path / "demo" / "render"
    assert len(list(frames.glob("frame_*.exr"))) == 9 and (frames / "contact_sheet.png").is_file()
    again = run("demo", "--out", tmp_path / "demo", "--frames", 3)
    assert again.returncode == 1 and "--overwrite" in again.stderr


def test_fit_brdf_needs_a_calibrated_capture(tmp_path):
    out = tmp_path / "capture"
    assert main(["capture", "--sim", "drying", "--frames", "2", "--interval", "60", "--out",
                 str(out), "--resolution", "48x36", "--texels", "8", "--no-calibration",
                 "--white-shots", "1"]) == 0
    missing = run("fit", "brdf", out, "--out", tmp_path / "tsv")
    assert missing.returncode == 1 and "run staf calibrate" in missing.stderr
    assert not (tmp_path / "tsv").exists()
    # Without wand and mirror ball, calibration keeps the design: the fit still runs.
    assert run("calibrate", out).returncode == 0
    done = run("fit", "brdf", out, "--out", tmp_path / "tsv", "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["frames"] == 2
    assert (tmp_path / "tsv" / "brdf_report.json").is_file()
    fit = run("fit", "staf", tmp_path / "tsv", "--out", tmp_path / "model")
    assert fit.returncode == 0, fit.stderr


def test_import_cave_round_trip(tmp_path):
    # The fixture writer of the CAVE reader's tests writes the database layout.
    spec = importlib.util.spec_from_file_location(
        "cave_fixtures", Path(__file__).parent / "core" / "test_cave.py")
    cave = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cave)
    src = cave.write_sample(tmp_path / "cave", sim=True)
    proc = run("import", "cave", src, "--out", tmp_path / "tsv", "--model-out", tmp_path / "m")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "tsv" / "tsv.json").is_file() and (tmp_path / "m" / "model.json").is_file()


def test_fit_only_some_parameters(fitted, tmp_path):
    proc = run("fit", "staf", fitted / "tsv", "--out", tmp_path / "m", "--parameters", "Ks,sigma",
               "--json")
    assert proc.returncode == 0, proc.stderr
    flat = {name: p["flat"] for name, p in json.loads(proc.stdout)["parameters"].items()}
    assert flat == {"Kd.R": True, "Kd.G": True, "Kd.B": True, "Ks": False, "sigma": False}
    proc = run("fit", "staf", fitted / "tsv", "--out", tmp_path / "n", "--parameters", "Kd")
    assert proc.returncode == 1 and "unknown Kd" in proc.stderr


def test_capture_and_calibrate_through_the_command_line(tmp_path):
    out = tmp_path / "capture"
    args = ["capture", "--sim", "charring", "--frames", "2", "--interval", "30", "--out", out,
            "--resolution", "40x30", "--leds", "80,84", "--white-shots", "1",
            "--texels", "8", "--sim-failed-lamp", "84", "--stage-repeatability", "3e-5",
            "--json"]
    done = run(*args)
    assert done.returncode == 0, done.stderr
    manifest = json.loads((out / "capture.json").read_text())
    assert manifest["plan"]["stage_repeatability_m"] == 3e-5  # the calibration's prior
    summary = json.loads(done.stdout)
    assert summary["faults"] == ["lamp failed: LED 84"]
    assert summary["units"] == 7  # response, wand, board, mirror ball, white, two frames
    # A second run refuses the used folder; --resume with the same line is a no-op.
    again = run(*args)
    assert again.returncode == 1 and "--resume" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1
    assert run(*args, "--resume").returncode == 0
    cal = run("calibrate", out, "--json")
    assert cal.returncode == 0, cal.stderr
    report = json.loads(cal.stdout)
    assert report["cameras"]["rms_reprojection_px"] < 0.5
    assert report["leds"]["located"] == 1  # LED 84 failed, so only LED 80 was seen


def test_a_capture_stopped_half_way_exits_143_naming_what_it_kept(tmp_path):
    """SIGTERM (a farm's stop) after the first units: the complete units are kept for
    ``--resume`` and named, and the exit is 143, not 0 (before: exit 0, so the farm took
    a third of a session for a finished one); the resume then finishes it."""
    import signal
    import time

    out = tmp_path / "capture"
    args = ["capture", "--sim", "drying", "--frames", "40", "--interval", "600", "--out", out,
            "--resolution", "40x30", "--leds", "80,84", "--white-shots", "1", "--texels",
            "8", "--no-calibration"]
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / "frames" / "0001").is_dir() and proc.poll() is None:
        assert time.monotonic() < deadline, "no frame was captured in 2 minutes"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err  # 38 frames (about 4 s here) were still to come
    assert err.strip().splitlines()[-1].endswith(
        f"of 42 units in {out} (complete units kept; the same command with --resume "
        "continues)"), err
    kept = json.loads((out / "capture.json").read_text())["units"]
    assert 0 < len(kept) < 42  # the response, white and 40 frames
    done = run(*args, "--resume")
    assert done.returncode == 0, done.stderr
    assert len(json.loads((out / "capture.json").read_text())["units"]) == 42


def test_capture_usage_errors(tmp_path):
    both = run("capture", "--sim", "drying", "--port", "/dev/null", "--frames", "1",
               "--interval", "1", "--out", tmp_path / "x")
    assert both.returncode == 2
    hw = run("capture", "--port", "/dev/null", "--frames", "1", "--interval", "1",
             "--out", tmp_path / "x")
    assert hw.returncode == 1 and "--camera-adapter" in hw.stderr
    res = run("capture", "--sim", "drying", "--frames", "1", "--interval", "1",
              "--out", tmp_path / "x", "--resolution", "big")
    assert res.returncode == 1 and "WIDTHxHEIGHT" in res.stderr
    assert not (tmp_path / "x").exists()
    cal = run("calibrate", tmp_path / "nowhere")
    assert cal.returncode == 1 and "no such capture folder" in cal.stderr


def test_render_of_a_model_folder_writes_unlit_and_lit_glsl_images_matching_eval(fitted,
                                                                                 tmp_path):
    import shutil

    assert shutil.which("Xvfb"), "Xvfb is not installed (make's set-up installs it as root)"
    out = tmp_path / "render"
    done = run("render", fitted / "truth", "--out", out, "--frames=-0.25:1.5:0.875",
               "--size", "32", "--json")
    assert done.returncode == 0, done.stderr
    assert len(json.loads(done.stdout)["files"]) == 6
    truth = StafModel.read(fitted / "truth")
    for t in (-0.25, 0.625, 1.5):
        unlit = read_exr(out / f"unlit_t{t:+.3f}.exr")
        ref = truth.evaluate(t)
        for k, name in enumerate(PARAMETER_NAMES):
            assert np.abs(unlit[name] - ref[..., k]).max() <= 1e-3, (t, name)
        lit = read_exr(out / f"lit_t{t:+.3f}.exr")
        assert lit["R"].shape == (32, 32) and np.isfinite(lit["R"]).all()
    again = run("render", fitted / "truth", "--out", out)
    assert again.returncode == 1 and "--overwrite" in again.stderr
    bad = run("render", fitted / "truth", "--out", tmp_path / "x", "--frames", "a:b")
    assert bad.returncode == 1 and "--frames" in bad.stderr
    mitsuba = run("render", fitted / "truth", "--out", tmp_path / "y", "--renderer", "mitsuba")
    assert mitsuba.returncode == 1 and "staf publish" in mitsuba.stderr
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_env_prints_the_plugin_paths():
    done = run("env")
    assert done.returncode == 0
    assert "export PXR_PLUGINPATH_NAME=" in done.stdout
    assert "usd_schemas" in done.stdout and "PXR_MTLX_PLUGIN_SEARCH_PATHS" in done.stdout


def test_publish_and_verify_through_the_command_line(fitted, tmp_path):
    done = run("publish", fitted / "model", "--name", "rust_tile", "--root", tmp_path)
    assert done.returncode == 0, done.stderr
    entry = Path(done.stdout.strip())
    assert entry == tmp_path / "rust_tile" / "v001" / "rust_tile.usda" and entry.is_file()
    ok = run("verify", entry.parent, "--json")
    assert ok.returncode == 0 and json.loads(ok.stdout)["version"] == "v001"
    (entry.parent / "textures" / "Kd_D.exr").write_bytes(b"garbage")
    bad = run("verify", entry)
    assert bad.returncode == 1 and "Kd_D.exr" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    name = run("publish", fitted / "model", "--name", "../up", "--root", tmp_path / "r")
    assert name.returncode == 1 and "asset name" in name.stderr
    assert not (tmp_path / "r").exists()


def test_eval_reads_a_published_asset(fitted, tmp_path):
    entry = Path(run("publish", fitted / "model", "--name", "evaluated", "--root",
                     tmp_path).stdout.strip())
    for source, name in ((fitted / "model", "model.exr"), (entry, "asset.exr")):
        done = run("eval", source, "--time", "0.35", "--out", tmp_path / name)
        assert done.returncode == 0, done.stderr
    a, b = read_exr(tmp_path / "model.exr"), read_exr(tmp_path / "asset.exr")
    from pipeline.core.staf import StafModel
    from pipeline.publish.encoding import encoding_bound

    bound = encoding_bound(StafModel.read(fitted / "model"), 0.35)
    for k, p in enumerate(PARAMETER_NAMES):  # as the textures' encodings allow
        assert np.abs(b[p] - a[p]).max() <= bound[k] + 4 * np.finfo(np.float32).eps * \
            np.abs(a[p]).max()


def test_publish_for_a_scene_through_the_command_line(fitted, tmp_path):
    from pxr import Usd

    import pipeline.publish  # noqa: F401  (a shot author needs the schema: staf env)

    full = Path(run("publish", fitted / "model", "--name", "shotted", "--root",
                    tmp_path).stdout.strip())
    stage = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(4)
    prim = stage.DefinePrim("/a")
    prim.GetReferences().AddReference(str(full))
    attr = stage.GetPrimAtPath("/a/mtl/STAF").GetAttribute("inputs:staf:time")
    for f in range(1, 5):
        attr.Set(0.1 * f, f)
    stage.GetRootLayer().Save()
    done = run("publish", fitted / "model", "--name", "shotted", "--root", tmp_path,
               "--for-scene", tmp_path / "shot.usda", "--resolution", "12", "--json")
    assert done.returncode == 0, done.stderr
    entry = Path(json.loads(done.stdout)["entry"])
    trim = json.loads((entry.parent / "report.json").read_text())["trim"]
    assert trim["time_range"] == pytest.approx([0.1, 0.4]) and trim["bytes_left_out"] > 0
    assert trim["shape"] == [12, 12]
    assert entry == tmp_path / "shotted" / "shots" / "shot" / "v001" / "shotted.usda"
    again = run("trim", full, "--scene", tmp_path / "shot.usda", "--resolution", "12", "--json")
    assert again.returncode == 0, again.stderr
    assert Path(json.loads(again.stdout)["entry"]) == entry.parents[1] / "v002" / entry.name
    assert sorted(p.name for p in (tmp_path / "shotted").iterdir()) == [
        ".latest.lock", "shots", "shotted.usda", "v001"]  # latest still the full v001
    bad = run("publish", fitted / "model", "--name", "shotted", "--root", tmp_path,
              "--for-scene", tmp_path / "nope.usda")
    assert bad.returncode == 1 and "no such scene" in bad.stderr


def test_eval_clamps_to_the_physical_range_and_says_how_often(tmp_path):
    """Issue 16: a model that extrapolates below zero (Kd.B here, as a fit of a rusting
    sample did) evaluates to Kd, Ks >= 0 and sigma >= 1e-4; the EXR's ``staf:clamped``
    attribute, the JSON summary and a note on stderr count the texels clamped."""
    from pipeline.core.exr import image_input
    from pipeline.core.synthetic import make_truth

    model = make_truth("rusting", (12, 16), seed=3)
    model.D[..., 2] -= np.percentile(model.evaluate(1.5, clamp=False)[..., 2], 30)
    model.write(tmp_path / "model")
    raw = model.evaluate(1.5, clamp=False)
    below = (raw < [0, 0, 0, 0, 1e-4]).sum((0, 1))
    assert below[2] > 0.2 * 12 * 16
    proc = run("eval", tmp_path / "model", "--time", 1.5, "--out", tmp_path / "e.exr", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["clamped"] == dict(zip(PARAMETER_NAMES, below.tolist(),
                                                          strict=True))
    channels = read_exr(tmp_path / "e.exr")
    assert channels["Kd.B"].min() == 0.0 and (channels["sigma"] >= 1e-4).all()
    np.testing.assert_array_equal(channels["Kd.B"], np.maximum(raw[..., 2], 0))
    with image_input(tmp_path / "e.exr") as inp:
        attribute = json.loads(inp.spec().get_string_attribute("staf:clamped"))
    assert attribute["Kd.B"] == below[2]
    proc = run("eval", tmp_path / "model", "--time", 1.5, "--out", tmp_path / "f.exr")
    assert proc.returncode == 0 and f"Kd.B {below[2]} of 192 texels" in proc.stderr
