"""`staf edit` end to end: every edit from the command line, input untouched, the edited
model publishes and renders like any other."""

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest

from pipeline.core.staf import StafModel
from pipeline.core.synthetic import make_truth


def run(*args):
    return subprocess.run([sys.executable, "-m", "pipeline", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def _digest(folder):
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    root = tmp_path_factory.mktemp("edit")
    make_truth("drying", (16, 20), seed=2).write(root / "model")
    return root


def _png(path, array):
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(array.shape[1], array.shape[0], array.shape[2], "uint8")
    out.open(str(path), spec)
    out.write_image(np.ascontiguousarray(array, np.uint8))
    out.close()


def test_every_edit_from_the_command_line(source, tmp_path):
    model_dir = source / "model"
    before = _digest(model_dir)
    mask = np.zeros((16, 20, 1), np.uint8)
    mask[6:9, 3:6] = 255
    _png(tmp_path / "mask.png", mask)
    photo = np.random.default_rng(0).integers(30, 200, (32, 40, 3)).astype(np.uint8)
    _png(tmp_path / "photo.png", photo)
    cases = {
        "normalize": [],
        "extrapolate": ["--range=-0.5:1.5", "--clamp-map", tmp_path / "clamp.exr"],
        "control": ["--mask", tmp_path / "mask.png", "--max-rate", "3"],
        "transfer": ["--photo", tmp_path / "photo.png"],
        "synthesize": ["--size", "40x24", "--seed", "3"],
    }
    for name, extra in cases.items():
        done = run("edit", name, model_dir, "--out", tmp_path / name, *extra, "--json")
        assert done.returncode == 0, (name, done.stderr)
        report = json.loads(done.stdout)
        assert report["edit"] == name
        edited = StafModel.read(tmp_path / name)
        assert edited.metadata["edits"][-1]["edit"] == name
        assert json.loads((tmp_path / name / "edit_report.json").read_text())["edit"] == name
    assert StafModel.read(tmp_path / "synthesize").shape == (24, 40)
    assert StafModel.read(tmp_path / "control").R[7, 4, 0] == pytest.approx(3.0, rel=0.1)
    assert (tmp_path / "clamp.exr").is_file()
    assert _digest(model_dir) == before  # the input is untouched


def test_bad_edits_fail_in_one_line_and_write_nothing(source, tmp_path):
    model_dir = source / "model"
    for args, message in (
            (["extrapolate", model_dir, "--range", "1:0"], "t0 < t1"),
            (["control", model_dir], "exactly one of"),
            (["control", model_dir, "--heat-source", "0.5,0.5"], "U,V,RADIUS"),
            (["transfer", model_dir, "--photo", tmp_path / "none.png"], "no such image"),
            (["synthesize", model_dir, "--size", "40x24", "--patch", "99"], "patch"),
            (["normalize", tmp_path / "nothing"], "neither a model folder")):
        done = run("edit", *args, "--out", tmp_path / "out")
        assert done.returncode == 1, (args, done.stderr)
        assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "out").exists()
    again = run("edit", "normalize", model_dir, "--out", model_dir)
    assert again.returncode == 1 and "is the input" in again.stderr
    again = run("edit", "normalize", model_dir, "--out", model_dir, "--overwrite")
    assert again.returncode == 1 and "is the input" in again.stderr  # never replaced


def test_an_edited_asset_publishes_and_renders(source, tmp_path):
    import mitsuba  # noqa: F401  (required: a missing one is a failure)
    published = run("publish", source / "model", "--name", "dry", "--root", tmp_path / "assets")
    assert published.returncode == 0, published.stderr
    layer = published.stdout.strip().splitlines()[-1].split()[-1]
    edited = run("edit", "normalize", layer, "--out", tmp_path / "uniform")
    assert edited.returncode == 0, edited.stderr
    again = run("publish", tmp_path / "uniform", "--name", "dry_uniform", "--root",
                tmp_path / "assets")
    assert again.returncode == 0, again.stderr
    entry = again.stdout.strip().splitlines()[-1].split()[-1]
    rendered = run("render", entry, "--time", "0.5", "--res", "16x12", "--spp", "2", "--out",
                   tmp_path / "frames")
    assert rendered.returncode == 0, rendered.stderr
    assert (tmp_path / "frames" / "frame_0000.5.png").is_file()  # named by its time
