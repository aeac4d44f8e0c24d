"""The damage harness: a flipped byte anywhere in a published version is refused by every
command that reads it, in one line naming the file, before anything is written."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

import pipeline.publish  # noqa: F401  (registers the schema plugin)
from pipeline.core.errors import InputError
from pipeline.core.synthetic import make_truth
from pipeline.publish.asset import publish

STAF = str(Path(sys.executable).with_name("staf"))


@pytest.fixture(scope="module")
def version(tmp_path_factory):
    """A published version and a shot (written by hand) that references it."""
    root = tmp_path_factory.mktemp("damage")
    make_truth("rusting", (12, 16), seed=5).write(root / "model")
    entry = publish(root / "model", "rust", root / "assets")
    (root / "shot.usda").write_text(f"""#usda 1.0
(
    defaultPrim = "World"
    startTimeCode = 1
    endTimeCode = 2
    upAxis = "Y"
    metersPerUnit = 1
)

def Xform "World"
{{
    def "Prop" (
        prepend references = @{entry.parents[1] / 'rust.usda'}@
    )
    {{
        over "mtl"
        {{
            over "STAF"
            {{
                float inputs:staf:time.timeSamples = {{ 1: 0.2, 2: 0.8 }}
            }}
        }}
    }}
    def Camera "cam"
    {{
        double3 xformOp:translate = (0, 0, 4)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
    def DistantLight "sun"
    {{
        float inputs:intensity = 1
        bool inputs:normalize = true
    }}
}}
""")
    return entry.parent, root


def _flipped(path: Path, offset: int):
    """Flip the bits of the byte at ``offset`` (a share of the file's length) in place;
    undone by calling it again."""
    path.chmod(path.stat().st_mode | 0o200)
    data = bytearray(path.read_bytes())
    data[min(int(offset * len(data)), len(data) - 1)] ^= 0xFF
    path.write_bytes(bytes(data))


def _readers(version_dir: Path, root: Path, out: Path):
    """Every way a published version is read, in this process: (name, call)."""
    from pipeline.core.shading.usd_material import read_asset
    from pipeline.publish.asset import trim
    from pipeline.publish.package import package
    from pipeline.render.shot import render
    from pipeline.render.web_view import export

    return [
        ("eval", lambda: read_asset(version_dir)),
        ("render asset", lambda: render(version_dir, out / "frames", [0.5], spp=1,
                                        resolution=(8, 8))),
        ("render shot", lambda: render(root / "shot.usda", out / "shot", [1.0], spp=1,
                                       resolution=(8, 8))),
        ("trim", lambda: trim(version_dir, root / "shot.usda", resolution=4)),
        ("package", lambda: package(version_dir, out / "rust.usdz")),
        ("view", lambda: export(version_dir, out / "page")),
    ]


def test_a_flipped_byte_in_any_file_of_a_version_is_refused_by_every_reader(version,
                                                                           tmp_path):
    """Every file of the version (layers, crate layers, each texture with all its MIP
    levels, the report, the manifest) at the middle byte, and the textures also near
    their start and end (a header, the coarsest MIP level): eval, render of the asset
    and of a shot that references it, trim, package and view all refuse, naming the
    file, and write nothing. Before: Storm drew a damaged MIP level black with exit 0,
    trim published from a version that failed verify, eval and Mitsuba read level 0
    only and never noticed."""
    version_dir, root = version
    files = sorted(p for p in version_dir.rglob("*") if p.is_file())
    assert len(files) > 10 and any(p.suffix == ".exr" for p in files)
    refusals = 0
    for file in files:
        offsets = (0.02, 0.5, 0.98) if file.suffix == ".exr" else (0.5,)
        for offset in offsets:
            _flipped(file, offset)
            try:
                for name, read in _readers(version_dir, root, tmp_path / "out"):
                    with pytest.raises(InputError) as refused:
                        read()
                    message = str(refused.value)
                    assert "\n" not in message
                    assert file.name in message or "manifest.json" in message, (name, file,
                                                                                message)
                    refusals += 1
            finally:
                _flipped(file, offset)
            assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
            assert not (version_dir.parent / "shots").exists()
            assert not (version_dir.parent / "packages").exists()
    print(f"{refusals} refusals over {len(files)} files")
    from pipeline.publish.asset import verify

    assert verify(version_dir)["version"] == "v001"  # every flip was undone


@pytest.mark.parametrize("command", ["eval", "render", "trim", "package", "view"])
def test_the_commands_refuse_a_damaged_version_in_one_line(version, tmp_path, command):
    version_dir, root = version
    texture = sorted((version_dir / "textures").glob("*.exr"))[0]
    argv = {"eval": ["eval", str(version_dir), "--time", "0.5", "--out",
                     str(tmp_path / "x.exr")],
            "render": ["render", str(root / "shot.usda"), "--out", str(tmp_path / "f"),
                       "--renderer", "storm", "--res", "8x8"],
            "trim": ["trim", str(version_dir), "--scene", str(root / "shot.usda")],
            "package": ["package", str(version_dir), "--out", str(tmp_path / "p.usdz")],
            "view": ["view", str(version_dir), "--export", str(tmp_path / "page")]}[command]
    _flipped(texture, 0.9)
    try:
        env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
        proc = subprocess.run([STAF, *argv], capture_output=True, text=True, env=env,
                              timeout=300)
    finally:
        _flipped(texture, 0.9)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert f"{texture.name}: checksum differs from the manifest" in lines[0]
    assert not list(tmp_path.iterdir())
