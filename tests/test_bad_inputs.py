"""The bad-input and fault corpus: every command against inputs a user gets wrong and
environments that break under it (read-only and full filesystems, links, files where
folders belong).

Each case runs the real ``staf`` console script in a fresh folder holding its own
copies of the inputs, and asserts: the exit code, exactly one line on stderr, the
line's reason (a pattern naming the culprit), every input byte for byte as it was,
and nothing left behind (no new file or folder, hidden ones included).
``python tests/test_bad_inputs.py`` prints the corpus table (case, command, exit
code, message).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import pipeline.publish  # noqa: F401  (registers the schema plugin before USD's registry loads)

STAF = str(Path(sys.executable).with_name("staf"))


@dataclass(frozen=True)
class Case:
    name: str
    argv: tuple[str, ...]
    reason: str                                  # regex the stderr line must match
    setup: Callable[[Path], None] | None = None  # damages the case folder's inputs
    code: int = 1
    mount: str | None = None                     # "ro" or "full": a tmpfs at ./mnt


# ---------------------------------------------------------------- inputs
SHOT = """#usda 1.0
(
    defaultPrim = "World"
    startTimeCode = 0
    endTimeCode = 2
    upAxis = "Y"
    metersPerUnit = 1
)

def Xform "World"
{{
    def "Prop" (
        prepend references = @{asset}@
    )
    {{
        over "mtl"
        {{
            over "STAF"
            {{
                float inputs:staf:time.timeSamples = {{ 0: 0, 1: {t1}, 2: 1 }}
            }}
        }}
    }}

    def Mesh "Board" (
        prepend apiSchemas = ["MaterialBindingAPI"]
    )
    {{
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
        point3f[] points = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)]
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] (
            interpolation = "vertex"
        )
        rel material:binding = <{binding}>
    }}

    def DistantLight "Sun"
    {{
        float inputs:intensity = 1
    }}
{camera}}}
"""
CAMERA = """
    def Camera "Camera"
    {
        double3 xformOp:translate = (0, 0, 5)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
"""


def shot(asset="./assets/rust/rust.usda", t1="0.5", binding="/World/Prop/mtl/STAF",
         camera=CAMERA):
    return SHOT.format(asset=asset, t1=t1, binding=binding, camera=camera)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A small TSV sample, its model, the model published, a shot of it, images."""
    from pipeline.core.exr import write_exr
    from pipeline.core.synthetic import write_synthetic_tsv
    from pipeline.core.tsv import TsvBrdf
    from pipeline.fit import FitOptions, fit_staf
    from pipeline.publish.asset import publish

    root = tmp_path_factory.mktemp("inputs")
    write_synthetic_tsv(root / "tsv", "rusting", (8, 8), 6, noise=0.01, seed=1)
    model, _ = fit_staf(TsvBrdf.read(root / "tsv"), FitOptions())
    model.write(root / "model")
    publish(root / "model", "rust", root / "assets")
    (root / "shot.usda").write_text(shot())
    for name, value in (("half", 0.5), ("zero", 0.0), ("minus2", -2.0)):
        write_exr(root / f"rate_{name}.exr", {"Y": np.full((8, 8), value, np.float32)})
    (root / "afile").write_text("not a folder\n")
    return root


def _snapshot(folder: Path) -> dict[str, str]:
    """Every path under ``folder`` (hidden ones too) -> its kind, mode and content hash."""
    out = {}
    for path in sorted(folder.rglob("*")):
        rel = str(path.relative_to(folder))
        if path.is_symlink():
            out[rel] = f"link {os.readlink(path)}"
        elif path.is_dir():
            out[rel] = f"dir {path.stat().st_mode & 0o777:o}"
        else:
            out[rel] = f"file {hashlib.sha256(path.read_bytes()).hexdigest()}"
    return out


@contextlib.contextmanager
def _mounted(folder: Path, kind: str | None):
    """A 64 KiB tmpfs at ``folder/mnt``: read-only, or filled to the last byte."""
    if kind is None:
        yield
        return
    mnt = folder / "mnt"
    mnt.mkdir()
    size = "64k"
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=755", "tmpfs", str(mnt)],
                   check=True, capture_output=True)
    try:
        if kind == "ro":
            subprocess.run(["mount", "-o", "remount,ro", str(mnt)], check=True)
        else:
            with contextlib.suppress(OSError), open(mnt / ".fill", "wb") as f:
                while True:
                    f.write(b"\0" * 4096)
                    f.flush()
        yield
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


def run_case(case: Case, inputs: Path, work: Path) -> tuple[int, list[str]]:
    work.mkdir(parents=True)
    for item in inputs.iterdir():
        target = work / item.name
        shutil.copytree(item, target, symlinks=True) if item.is_dir() else \
            shutil.copy2(item, target)
    if case.setup is not None:
        case.setup(work)
    with _mounted(work, case.mount):
        before = _snapshot(work)
        env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
        proc = subprocess.run([STAF, *case.argv], cwd=work, capture_output=True, text=True,
                              env=env, timeout=300)
        after = _snapshot(work)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == case.code, (case.name, proc.returncode, proc.stderr[-3000:])
    assert len(lines) == 1, (case.name, proc.stderr[-3000:])
    assert re.search(case.reason, lines[0]), (case.name, lines[0])
    assert after == before, (case.name, {k: (before.get(k), after.get(k))
                                         for k in set(before) | set(after)
                                         if before.get(k) != after.get(k)})
    return proc.returncode, lines


# ---------------------------------------------------------------- damage
def _edit_json(rel: str, change: Callable[[dict], object]):
    def setup(work: Path):
        path = work / rel
        data = json.loads(path.read_text())
        change(data)
        path.write_text(json.dumps(data))
    return setup


def _write(rel: str, text: str | bytes):
    def setup(work: Path):
        path = work / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return setup


def _remove(rel: str):
    def setup(work: Path):
        path = work / rel
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    return setup


def _symlink(rel: str, target: str):
    def setup(work: Path):
        (work / rel).parent.mkdir(parents=True, exist_ok=True)
        os.symlink(target, work / rel)
    return setup


def _set(data: dict, key, value):
    data[key] = value


def _both(*setups):
    def setup(work: Path):
        for s in setups:
            s(work)
    return setup


MODEL_JSON = "model/model.json"
TSV_JSON = "tsv/tsv.json"
FIT = ("fit", "staf", "tsv", "--out", "out")
EVAL = ("eval", "model", "--time", "0.5", "--out", "x.exr")
PUBLISH = ("publish", "model", "--name", "leaf", "--root", "pub")
RENDER = ("render", "shot.usda", "--out", "frames", "--res", "16x16", "--spp", "1")
FRAME0 = "tsv/frames/frame_0000.exr"
CAPTURE = ("capture", "--sim", "drying", "--frames", "1", "--interval", "1", "--out", "cap")

CASES = [
    # --- fit staf: the TSV folder
    Case("tsv folder missing", ("fit", "staf", "nope", "--out", "out"), r"nope"),
    Case("tsv.json not JSON", FIT, r"tsv\.json.*JSON", _write(TSV_JSON, "{oops")),
    Case("tsv.json height -3", FIT, r"tsv\.json.*height", _edit_json(
        TSV_JSON, lambda d: _set(d, "height", -3))),
    Case("tsv.json width a string", FIT, r"tsv\.json.*width", _edit_json(
        TSV_JSON, lambda d: _set(d, "width", "eight"))),
    Case("tsv.json wrong format", FIT, r"tsv\.json", _edit_json(
        TSV_JSON, lambda d: _set(d, "format", "something-else"))),
    Case("tsv.json unknown parameter", FIT, r"tsv\.json.*param", _edit_json(
        TSV_JSON, lambda d: _set(d, "parameters", ["Kd.R", "Kd.G", "Kd.B", "Ks", "rough"]))),
    Case("tsv frame path escapes the folder", FIT, r"frame.*outside|outside.*tsv",
         _edit_json(TSV_JSON, lambda d: d["frames"].__setitem__(
             0, "../../../../etc/passwd"))),
    Case("tsv frame path absolute", FIT, r"frame.*outside|outside.*tsv",
         _edit_json(TSV_JSON, lambda d: d["frames"].__setitem__(0, "/etc/passwd"))),
    Case("tsv frame missing", FIT, r"frame_0000\.exr", _remove(FRAME0)),
    Case("tsv frame not an EXR", FIT, r"frame_0000\.exr", _write(FRAME0, b"garbage" * 9)),
    Case("tsv frame truncated", FIT, r"frame_0000\.exr",
         lambda w: (w / FRAME0).write_bytes((w / FRAME0).read_bytes()[:300])),
    Case("tsv times.json missing", FIT, r"times\.json", _remove("tsv/times.json")),
    Case("tsv times.json NaN", FIT, r"times\.json.*(finite|NaN)",
         _write("tsv/times.json", '{"times": [0, NaN, 0.4, 0.6, 0.8, 1], '
                '"duration_s": 1, "start": null}')),
    Case("tsv times count differs", FIT, r"times", _write(
        "tsv/times.json", '{"times": [0, 1], "duration_s": 1, "start": null}')),
    # --- fit staf: options and outputs
    Case("fit out not empty", FIT, r"out.*not empty.*--overwrite", _write("out/keep", "x")),
    Case("fit out is a file", ("fit", "staf", "tsv", "--out", "afile"), r"afile.*not a folder"),
    Case("fit out on read-only fs", ("fit", "staf", "tsv", "--out", "mnt/m"),
         r"mnt/m.*Read-only", mount="ro"),
    Case("fit out on full fs", ("fit", "staf", "tsv", "--out", "mnt/m"),
         r"mnt/m.*No space left", mount="full"),
    Case("fit report is a folder", (*FIT, "--report", "model"), r"model"),
    Case("fit --curves abc", (*FIT, "--curves", "abc"), r"--curves"),
    Case("fit --parameters unknown", (*FIT, "--parameters", "Kd.R,gloss"), r"gloss"),
    # Counts, sizes and times are bounded by the parser, the bound named: usage errors.
    Case("fit --subset 0", (*FIT, "--subset", "0"), r"--subset: 0 is outside 1\.\.", code=2),
    Case("fit --coherence -1", (*FIT, "--coherence", "-1"),
         r"--coherence: -1 is outside 0\.\.100", code=2),
    # --- eval
    Case("eval model missing", ("eval", "nope", "--time", "0", "--out", "x.exr"), r"nope"),
    Case("eval --time nan", ("eval", "model", "--time", "nan", "--out", "x.exr"),
         r"--time: expected a finite number, got 'nan'", code=2),
    Case("eval --time inf", ("eval", "model", "--time", "inf", "--out", "x.exr"),
         r"--time: expected a finite number, got 'inf'", code=2),
    Case("eval --time 1e308", ("eval", "model", "--time", "1e308", "--out", "x.exr"),
         r"--time: 1e\+308 is outside the range", code=2),
    Case("eval out folder missing", ("eval", "model", "--time", "0", "--out", "no/x.exr"),
         r"no\b.*(no such|not exist)"),
    Case("eval out exists", EVAL, r"x\.exr.*exists.*--overwrite", _write("x.exr", "old")),
    Case("eval out is a folder", ("eval", "model", "--time", "0", "--out", "model"),
         r"model"),
    Case("eval out read-only", ("eval", "model", "--time", "0", "--out", "mnt/x.exr"),
         r"mnt/x\.exr.*Read-only", mount="ro"),
    Case("eval out full", ("eval", "model", "--time", "0", "--out", "mnt/x.exr"),
         r"mnt/x\.exr.*No space", mount="full"),
    Case("model.json not JSON", EVAL, r"model\.json", _write(MODEL_JSON, "[1, 2")),
    Case("model.json phi NaN sample", EVAL, r"model\.json.*Kd\.R.*(finite|NaN)",
         _edit_json(MODEL_JSON, lambda d: d["phi"]["Kd.R"]["samples"].__setitem__(3, None))),
    Case("model.json phi domain reversed", EVAL, r"model\.json.*Kd\.G.*domain",
         _edit_json(MODEL_JSON, lambda d: _set(d["phi"]["Kd.G"], "domain", [1.0, 0.0]))),
    Case("model.json phi one sample", EVAL, r"model\.json.*Ks",
         _edit_json(MODEL_JSON, lambda d: _set(d["phi"]["Ks"], "samples", [0.5]))),
    Case("model A.exr missing", EVAL, r"A\.exr", _remove("model/A.exr")),
    Case("model R.exr garbage", EVAL, r"R\.exr", _write("model/R.exr", b"\x76\x2f\x31\x01xx")),
    Case("model height mismatch", EVAL, r"model\.json|A\.exr", _edit_json(
        MODEL_JSON, lambda d: _set(d, "height", 9))),
    # --- synth
    Case("synth --noise nan", ("synth", "--noise", "nan", "--out", "s"), r"noise.*nan",
         code=2),
    Case("synth --noise -1", ("synth", "--noise", "-1", "--out", "s"), r"noise.*-1", code=2),
    Case("synth --size 0", ("synth", "--size", "0", "--out", "s"),
         r"--size: 0 is outside 1\.\.16384", code=2),
    Case("synth --frames 0", ("synth", "--frames", "0", "--out", "s"),
         r"--frames: 0 is outside 1\.\.100000", code=2),
    Case("synth --process bogus", ("synth", "--process", "bogus", "--out", "s"),
         r"--process.*'bogus'.*--help", code=2),
    Case("synth out read-only", ("synth", "--size", "8", "--out", "mnt/s"),
         r"mnt/s.*Read-only", mount="ro"),
    Case("synth out full", ("synth", "--size", "32", "--frames", "10", "--out", "mnt/s"),
         r"mnt/s.*No space", mount="full"),
    Case("synth out not empty", ("synth", "--size", "8", "--out", "model"),
         r"model.*not empty"),
    # --- publish
    Case("publish bad name", ("publish", "model", "--name", "a/b", "--root", "pub"),
         r"a/b"),
    Case("publish model missing", ("publish", "nope", "--name", "leaf", "--root", "pub"),
         r"nope"),
    Case("publish root is a file", ("publish", "model", "--name", "leaf", "--root", "afile"),
         r"afile.*not a folder"),
    Case("publish asset folder dangling link", PUBLISH, r"pub/leaf.*link",
         _symlink("pub/leaf", "../nowhere")),
    Case("publish asset folder a link", PUBLISH, r"pub/leaf.*link",
         _both(_write("elsewhere/keep", "x"), _symlink("pub/leaf", "../elsewhere"))),
    Case("publish root read-only", ("publish", "model", "--name", "leaf", "--root", "mnt"),
         r"mnt.*Read-only", mount="ro"),
    Case("publish root full", ("publish", "model", "--name", "leaf", "--root", "mnt"),
         r"mnt.*No space", mount="full"),
    Case("publish --for-scene empty USD", (*PUBLISH, "--for-scene", "empty.usda"),
         r"empty\.usda", _write("empty.usda", "")),
    Case("publish --for-scene malformed USD", (*PUBLISH, "--for-scene", "bad.usda"),
         r"bad\.usda", _write("bad.usda", "#usda 1.0\ndef Xform \"W\" {\n  oops\n")),
    Case("publish --for-scene missing", (*PUBLISH, "--for-scene", "nope.usda"), r"nope\.usda"),
    Case("publish --for-scene drives nothing", (*PUBLISH, "--for-scene", "plain.usda"),
         r"plain\.usda", _write("plain.usda", '#usda 1.0\ndef Xform "W"\n{\n}\n')),
    Case("publish --resolution 0", (*PUBLISH, "--resolution", "0"),
         r"--resolution: 0 is outside 1\.\.", code=2),
    Case("publish --resolution -3", (*PUBLISH, "--resolution", "-3"),
         r"--resolution: -3 is outside 1\.\.", code=2),
    # --- trim
    Case("trim missing asset", ("trim", "nope.usda", "--scene", "nope2.usda"), r"nope\.usda"),
    Case("trim --scene missing", ("trim", "assets/rust/v001", "--scene", "nope.usda"),
         r"nope\.usda"),
    Case("trim --scene drives nothing", ("trim", "assets/rust/v001", "--scene", "plain.usda"),
         r"plain\.usda", _write("plain.usda", '#usda 1.0\ndef Xform "W"\n{\n}\n')),
    # --- verify
    Case("verify manifest not JSON", ("verify", "assets/rust/v001"), r"manifest\.json",
         _write("assets/rust/v001/manifest.json", "{{{")),
    Case("verify manifest not an object", ("verify", "assets/rust/v001"), r"manifest\.json",
         _write("assets/rust/v001/manifest.json", "[1]")),
    Case("verify texture corrupted", ("verify", "assets/rust/v001"), r"Kd_A\.exr",
         lambda w: (w / "assets/rust/v001/textures/Kd_A.exr").write_bytes(b"x" * 50)),
    Case("verify texture missing", ("verify", "assets/rust/v001"), r"Ks_R\.exr",
         _remove("assets/rust/v001/textures/Ks_R.exr")),
    Case("verify not an asset", ("verify", "model"), r"model"),
    Case("verify missing", ("verify", "nope"), r"nope"),
    # --- view
    Case("view missing asset", ("view", "nope.usda", "--export", "page"), r"nope\.usda"),
    Case("view not an asset", ("view", "plain.usda", "--export", "page"),
         r"plain\.usda.*StafTimeVaryingMaterialAPI",
         _write("plain.usda", '#usda 1.0\ndef Xform "W"\n{\n}\n')),
    Case("view texture missing", ("view", "assets/rust/v001", "--export", "page"),
         r"Ks_R\.exr: missing from the published version",
         _remove("assets/rust/v001/textures/Ks_R.exr")),
    Case("view --export exists", ("view", "assets/rust/v001", "--export", "model"),
         r"model: already exists"),
    Case("view --export read-only", ("view", "assets/rust/v001", "--export", "mnt/page"),
         r"mnt.*Read-only", mount="ro"),
    Case("view --port 70000", ("view", "assets/rust/v001", "--port", "70000"),
         r"--port: 70000 is outside 0\.\.65535", code=2),
    # --- render
    Case("render shot missing", ("render", "nope.usda", "--out", "frames"), r"nope\.usda"),
    Case("render --time nan", (*RENDER, "--time", "nan"), r"--time.*finite.*nan", code=2),
    Case("render --time inf", (*RENDER, "--time", "inf"), r"--time.*finite.*inf", code=2),
    # The shot's own frames 0, 1, 2: its sample at 1 is the bad one.
    Case("render staf:time sample inf", RENDER, r"staf:time: inf at time code 1\b",
         _write("shot.usda", shot(t1="inf"))),
    Case("render shot references a missing asset", RENDER, r"missing\.usda",
         _write("shot.usda", shot(asset="./assets/missing.usda"))),
    Case("render binding a missing material", RENDER, r"/World/Prop/mtl/Nope",
         _write("shot.usda", shot(binding="/World/Prop/mtl/Nope"))),
    Case("render shot without a camera", RENDER, r"[Cc]amera",
         _write("shot.usda", shot(camera=""))),
    Case("render --res 0x0", ("render", "shot.usda", "--out", "frames", "--res", "0x0"),
         r"--res.*at least 1", code=2),
    Case("render --res 96by72", ("render", "shot.usda", "--out", "frames", "--res", "96by72"),
         r"--res.*WIDTHxHEIGHT", code=2),
    Case("render --spp 0", ("render", "shot.usda", "--out", "frames", "--spp", "0"),
         r"--spp: 0 is outside 1\.\.65536", code=2),
    Case("render --frames step 0", ("render", "shot.usda", "--out", "frames",
                                    "--frames", "0:2:0"), r"--frames|step"),
    Case("render --camera missing", (*RENDER, "--camera", "/World/Nope"), r"/World/Nope"),
    Case("render --portable with mitsuba", (*RENDER, "--portable"),
         r"--portable applies to glsl and storm; mitsuba renders the exact model"),
    Case("render --renderer unknown", (*RENDER, "--renderer", "arnold"),
         r"--renderer.*invalid choice.*arnold", code=2),
    Case("publish --preview-size 0", (*PUBLISH, "--preview-size", "0"),
         r"--preview-size: 0 is outside 1\.\.", code=2),
    Case("publish --preview-keyframes nan", (*PUBLISH, "--preview-keyframes", "0,nan"),
         r"--preview-keyframes.*finite", code=2),
    Case("render out is a file", ("render", "shot.usda", "--out", "afile", "--res", "16x16"),
         r"afile"),
    Case("render out read-only", ("render", "shot.usda", "--out", "mnt/f", "--res", "16x16",
                                  "--spp", "1"), r"mnt/f.*Read-only", mount="ro"),
    # --- edit
    Case("edit normalize replaces its input", ("edit", "normalize", "model", "--out", "model",
                                               "--overwrite"), r"model.*(input|itself)"),
    Case("edit normalize model missing", ("edit", "normalize", "nope", "--out", "e"), r"nope"),
    Case("edit extrapolate bad range", ("edit", "extrapolate", "model", "--out", "e",
                                        "--range", "a:b"), r"--range"),
    Case("edit extrapolate nan range", ("edit", "extrapolate", "model", "--out", "e",
                                        "--range", "0:nan"), r"finite t0 < t1.*nan"),
    Case("edit extrapolate empty range", ("edit", "extrapolate", "model", "--out", "e",
                                          "--range", "1:1"), r"finite t0 < t1"),
    Case("edit control mesh missing", ("edit", "control", "model", "--out", "e",
                                       "--mesh", "nope.usda"), r"nope\.usda"),
    Case("edit control rate image constant 0.5", ("edit", "control", "model", "--out", "e",
                                                  "--rate-image", "rate_half.exr"),
         r"rate_half\.exr.*constant"),
    Case("edit control rate image 0", ("edit", "control", "model", "--out", "e",
                                       "--rate-image", "rate_zero.exr"), r"rate_zero\.exr"),
    Case("edit control rate image -2", ("edit", "control", "model", "--out", "e",
                                        "--rate-image", "rate_minus2.exr"),
         r"rate_minus2\.exr"),
    Case("edit control rate image missing", ("edit", "control", "model", "--out", "e",
                                             "--rate-image", "nope.exr"), r"nope\.exr"),
    Case("edit control nothing to control with", ("edit", "control", "model", "--out", "e"),
         r"--mask|--rate-image|--heat-source|--mesh"),
    Case("edit control heat source malformed", ("edit", "control", "model", "--out", "e",
                                                "--heat-source", "1,2"), r"--heat-source"),
    Case("edit transfer photo missing", ("edit", "transfer", "model", "--out", "e",
                                         "--photo", "nope.exr"), r"nope\.exr"),
    Case("edit synthesize huge", ("edit", "synthesize", "model", "--out", "e",
                                  "--size", "100000x100000"), r"--size.*too large", code=2),
    Case("edit synthesize 0x0", ("edit", "synthesize", "model", "--out", "e",
                                 "--size", "0x0"), r"--size.*at least 1", code=2),
    Case("edit synthesize 10by10", ("edit", "synthesize", "model", "--out", "e",
                                    "--size", "10by10"), r"--size.*WIDTHxHEIGHT", code=2),
    Case("edit out read-only", ("edit", "normalize", "model", "--out", "mnt/e"),
         r"mnt/e.*Read-only", mount="ro"),
    Case("edit out full", ("edit", "normalize", "model", "--out", "mnt/e"),
         r"mnt/e.*No space", mount="full"),
    # --- import, capture, calibrate, fit brdf, demo
    Case("import cave missing", ("import", "cave", "nope", "--out", "i"), r"nope"),
    Case("import cave no info file", ("import", "cave", "model", "--out", "i"), r"model"),
    Case("capture --resolution 0x0", (*CAPTURE, "--resolution", "0x0"), r"--resolution"),
    Case("capture --leds a,b", (*CAPTURE, "--leds", "a,b"), r"--leds"),
    Case("capture --stage-repeatability 0", (*CAPTURE, "--stage-repeatability", "0"),
         r"stage's repeatability must be a positive number of metres"),
    Case("capture --stage-repeatability nan", (*CAPTURE, "--stage-repeatability", "nan"),
         r"stage's repeatability must be a positive number of metres"),
    Case("capture --sim-fault-rate -1", (*CAPTURE, "--sim-fault-rate", "-1"),
         r"--sim-fault-rate"),
    Case("capture --sim-fault-rate 2", (*CAPTURE, "--sim-fault-rate", "2"),
         r"--sim-fault-rate"),
    Case("capture --out is a file", ("capture", "--sim", "drying", "--frames", "1",
                                     "--interval", "1", "--out", "afile"), r"afile"),
    Case("calibrate missing", ("calibrate", "nope"), r"nope"),
    Case("calibrate not a capture", ("calibrate", "model"), r"model"),
    Case("fit brdf missing capture", ("fit", "brdf", "nope", "--out", "b"), r"nope"),
    Case("fit brdf not a capture", ("fit", "brdf", "model", "--out", "b"), r"model"),
    Case("demo --resolution 96by72", ("demo", "--resolution", "96by72", "--out", "d"),
         r"--resolution.*WIDTHxHEIGHT", code=2),
]


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_is_one_line_and_changes_nothing(case, inputs, tmp_path):
    if case.mount and os.geteuid() != 0:
        pytest.fail("the read-only and full-filesystem cases mount a tmpfs: run as root "
                    "(CI does)")
    run_case(case, inputs, tmp_path / "case")


def test_the_corpus_is_large_and_its_names_distinct():
    assert len(CASES) >= 80
    assert len({c.name for c in CASES}) == len(CASES)


if __name__ == "__main__":  # the corpus table
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        factory = type("F", (), {"mktemp": lambda self, n: Path(tempfile.mkdtemp(dir=tmp))})()
        base = inputs.__wrapped__(factory)
        failed = 0
        for i, case in enumerate(CASES):
            try:
                code, lines = run_case(case, base, Path(tmp) / f"case{i}")
                status, msg = "pass", lines[0]
            except AssertionError as exc:
                failed += 1
                status, msg, code = "FAIL", str(exc)[:300], "-"
            print(f"| {case.name} | staf {' '.join(case.argv)} | {code} | {status} | "
                  f"{msg.replace('|', '/')} |")
        print(f"{len(CASES) - failed} of {len(CASES)} pass")
