"""Issue 39's 1K run in the suite: a fitted 128x128 rusting sample synthesized to
1024x1024, then published, verified, trimmed for a shot, packaged, evaluated and drawn
in Storm, each ``staf`` command a new process measured by ``benchmarks/_process.py``
(the helper ``bench_studio.py`` times the full sizes with). Behaviour only: each command
succeeds, the version is intact, its textures are 1024x1024 at level 0 with their MIP
levels, the trimmed maps are what the shot's camera needs, Storm's frame is drawn; and
every process stays under the issue's limit of 4 GiB. No wall-time asserts."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SIZE = 1024
LIMIT_MIB = 4096  # the peak resident memory, a process


def _load(name: str):
    """A module of benchmarks/ (as tests/capture/test_line_faults.py loads one)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # bench_studio imports _process by this name
    spec.loader.exec_module(module)
    return module


def _levels(path: Path) -> list[tuple[int, int]]:
    """(width, height) of each MIP level of a texture."""
    from pipeline.core.interrupts import native

    oiio = native("OpenImageIO")
    image = oiio.ImageInput.open(str(path))
    assert image is not None, oiio.geterror()
    levels = []
    while image.seek_subimage(0, len(levels)):
        levels.append((image.spec().width, image.spec().height))
    image.close()
    return levels


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    """Every command run once: ``(work folder, {stage: Measured})``."""
    process, bench = _load("_process"), _load("bench_studio")
    work = tmp_path_factory.mktemp("studio1k")
    runs = {}

    def staf(stage, *args):
        done = process.staf_process(ROOT, *map(str, args), timeout=1200)
        runs[stage] = done
        assert done.returncode == 0, f"{stage}: staf {' '.join(done.argv[3:])}\n" \
            f"{done.stderr[-3000:]}"
        return done

    staf("synth", "synth", "--process", "rusting", "--size", 128, "--frames", 8,
         "--out", work / "tsv")
    staf("fit", "fit", "staf", work / "tsv", "--out", work / "model")
    staf("synthesize", "edit", "synthesize", work / "model", "--size", f"{SIZE}x{SIZE}",
         "--seed", 1, "--out", work / "model_1k")
    published = json.loads(staf("publish", "publish", work / "model_1k", "--name", "rust1k",
                                "--root", work / "assets", "--json").stdout)
    version = Path(published["entry"]).parent
    staf("verify", "verify", version)
    # A shot whose camera sees the board 500 of its 512 pixels across: two texels a
    # pixel, so trimming fits maps half the size.
    shot = bench.write_shot(work / "shot_half.usda", work / "assets" / "rust1k" /
                            "rust1k.usda", image=512, visible=2.0 * 512 / 500)
    trimmed = json.loads(staf("trim", "trim", work / "assets" / "rust1k", "--scene", shot,
                              "--json").stdout)
    packaged = json.loads(staf("package", "package", version, "--json").stdout)
    staf("eval", "eval", version, "--time", 0.5, "--out", work / "eval.exr")
    staf("storm", "render", version, "--renderer", "storm", "--time", 0.5,
         "--out", work / "storm")
    return {"work": work, "runs": runs, "version": version,
            "trimmed": Path(trimmed["entry"]).parent, "package": Path(packaged["path"])}


def test_every_process_stays_under_the_memory_limit(studio):
    runs = studio["runs"]
    assert set(runs) == {"synth", "fit", "synthesize", "publish", "verify", "trim",
                         "package", "eval", "storm"}
    peaks = {stage: done.peak_mib for stage, done in runs.items()}
    print("; ".join(f"{stage} {done.seconds:.1f} s, {done.peak_mib:.0f} MiB"
                    for stage, done in runs.items()))  # shown with -s; not judged
    assert all(50 < peak < LIMIT_MIB for peak in peaks.values()), peaks


def test_the_published_version_is_sound_at_1k_with_its_mip_levels(studio):
    assert "v001 intact" in studio["runs"]["verify"].stdout
    textures = sorted((studio["version"] / "textures").glob("*_[ADRO].exr"))
    assert len(textures) >= 8, textures  # A, D, R, O of each fitted group
    for texture in textures:
        levels = _levels(texture)
        assert levels[0] == (SIZE, SIZE), (texture.name, levels)
        assert len(levels) == 11 and levels[-1] == (1, 1), (texture.name, levels)


def test_the_trimmed_version_has_the_maps_its_shot_needs(studio):
    report = json.loads((studio["trimmed"] / "report.json").read_text())["trim"]
    seen = report["resolution_from_cameras"]
    assert seen["resolution"] == SIZE // 2 and 2 <= seen["texels_per_pixel"] < 3, seen
    assert report["shape"] == [SIZE // 2] * 2
    for texture in sorted((studio["trimmed"] / "textures").glob("*_[ADRO].exr")):
        assert _levels(texture)[0] == (SIZE // 2, SIZE // 2), texture.name


def test_the_package_and_the_evaluation(studio):
    from pipeline.core.exr import read_exr

    assert studio["package"].suffix == ".usdz" and studio["package"].stat().st_size > 0
    channels = read_exr(studio["work"] / "eval.exr")
    for name, plane in channels.items():
        assert plane.shape == (SIZE, SIZE) and np.isfinite(plane).all(), name


def test_storm_draws_the_1k_asset(studio):
    from pipeline.core.exr import read_exr
    from pipeline.render.shot import rendered_frames

    report = json.loads((studio["work"] / "storm" / "render.json").read_text())
    assert report["renderer"].lower().startswith("storm") and not report["warnings"]
    (frame,) = rendered_frames(studio["work"] / "storm")
    channels = read_exr(frame)
    rgb = np.stack([channels[c] for c in "RGB"], -1).astype(np.float64)
    assert rgb.shape == (512, 512, 3) and np.isfinite(rgb).all()
    assert rgb.mean() > 1e-3 and rgb.std() > 1e-3  # lit, and not one flat colour
