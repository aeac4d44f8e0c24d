"""Benchmark: the whole pipeline at studio resolution, stage by stage (issue 39).

Usage::

    .venv/bin/python benchmarks/bench_studio.py [--sizes 400,1024,2048,4096]
        [--processes rusting,drying] [--frames 30] [--out build/bench-studio]
        [--timeout 3600] [--smoke]

Per process, a synthetic sample of the first size squared texels over ``--frames``
frames (``staf synth --process P --size 400 --frames 30``) is fitted (``staf fit
staf``): the first row's model. Each larger size is made from it by ``staf edit
synthesize MODEL --size NxN --seed 1`` (the "synthesize" column). Then, for each
size's model, every stage is ``python -m pipeline ...`` as a new process of this
checkout, measured by ``benchmarks/_process.py``: wall seconds and peak resident
memory (``wait4``'s ``ru_maxrss``: the largest single process of the command's tree,
Storm's worker and Chromium included, not their sum)::

    publish   staf publish MODEL --name P_N --root OUT/assets --json
              (every factor texture with its fitted MIP levels, as publish always writes)
    verify    staf verify OUT/assets/P_N/v001 --json
    trim      staf trim OUT/assets/P_N --scene OUT/shots/P_N/shot_1k.usda --json
              (a shot written here: the asset's board filling 1000 of its camera's 1024
              pixels across, its time 0 to 1 over frames 1 to 4; trim's own measure of
              the camera gives the maps' resolution: 1024 from a 4096 or 2048 asset,
              the full maps below two texels a pixel)
    package   staf package OUT/assets/P_N/v001 --json
    eval      staf eval OUT/assets/P_N/v001 --time 0.5 --out OUT/work/.../eval.exr
    storm     staf render OUT/assets/P_N/v001 --renderer storm --time 0.5 --out ...
              (the lookdev scene at the command's defaults: 512x512, one frame; the
              process's wall time is the "first frame": start-up, Xvfb, Storm's worker,
              the textures' load and the frame)
    mitsuba   staf render OUT/assets/P_N/v001 --time 0.5 --out ...
              (the defaults: 512x512, 64 samples a pixel)
    page      staf view OUT/assets/P_N/v001 --export OUT/renders/P_N/page
              (the lookdev page written as static files)
    page load benchmarks/_page_load.py: that page served statically and opened in
              headless Chromium at 512x512 until its first frame (``stafView.ready``)

and the published version's bytes. The largest size of the first process also gets
the Storm contact sheet: ``staf render VERSION --renderer storm --frames
0:1:0.3333333333`` (the lookdev scene at global times 0, 1/3, 2/3, 1: an asset's own
default is 0, 0.5, 1), its frames laid side by side with their time labels by the
render command's own contact-sheet helper, and a crop at 1:1: ``staf render`` of a
second shot whose camera looks straight at the middle of the board from so close that
its 512x512 pixels span 512 texels (a texel a pixel, a 4096 texture's eighth across;
the whole texture below 512 texels). Both are Storm frames, timed like the others.

Baseline: at 4096 squared the code before issue 39 could not run at all, so the only
baseline is the issue's own figures. Every stage's peak is printed against the
issue's limit of 4 GiB a process, and as ratios to its goals: synthesize at most
300 s and publish at most 60 s at 4096 squared, the published asset at most 60 MB
(10^6 bytes) at 4096 squared, Storm's first frame at most 10 s at every size. A ratio
above 1 misses the goal.

Writes ``bench_studio.json`` (every command line, figure and error), ``bench_studio.md``
(a table: a row per process and size, a column per stage, each cell "12.3 s,
456 MiB"; then the ratios), ``storm_contact_sheet.png`` and ``storm_crop_1to1.png`` to
``--out`` (default ``build/bench-studio``; the assets, renders and pages stay under it,
``assets/``, ``renders/``, ``shots/``, ``work/``, replaced on each run). A failing
stage's one-line error is its cell (the stages that need its output are skipped); the
script goes on and exits 1 at the end.

``--smoke``: ``--processes rusting --sizes 48,96 --frames 6`` (unless given): every
stage, the contact sheet and the crop, in about a minute and a half on two cores.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _process import Measured, measure, staf_process

ROOT = Path(__file__).resolve().parents[1]
LIMIT_MIB = 4096.0  # the memory limit, a process
GOALS = {"synthesize_s": 300.0, "publish_s": 60.0, "asset_bytes": 60e6, "storm_s": 10.0}
GOAL_SIZE = 4096  # the size the synthesize, publish and asset goals are set at
STAGES = ("synthesize", "publish", "verify", "trim", "package", "eval", "storm", "mitsuba",
          "page", "page_load")
STAGE_NAMES = {"page": "page export", "page_load": "page load"}
#: The trim shot: its camera's image side, and the pixels the board spans across it.
SHOT_IMAGE, SHOT_BOARD_PIXELS = 1024, 1000
CROP = 512  # the 1:1 crop's side in pixels
FOCAL, APERTURE = 200.0, 36.0  # the shots' long lens (a narrow view: near-orthographic)


def write_shot(path: Path, asset_pointer: Path, *, image: int, visible: float,
               frames: int = 4) -> Path:
    """A shot of the asset's material on a 2x2 board (st 0..1 over it) seen straight on
    by a camera whose ``image`` pixels across span ``visible`` units at the board; the
    material's time runs from 0 at frame 1 to 1 at frame ``frames``."""
    import os

    path.parent.mkdir(parents=True, exist_ok=True)
    rel = os.path.relpath(asset_pointer, path.parent)
    distance = visible * FOCAL / APERTURE
    times = "\n".join(f"                    {1 + i}: {i / (frames - 1):.6g},"
                      for i in range(frames))
    path.write_text(f'''#usda 1.0
(
    doc = """bench_studio.py: the asset's material on a board, seen straight on; {image}
    pixels across span {visible:.6g} of the board's 2 units."""
    defaultPrim = "World"
    startTimeCode = 1
    endTimeCode = {frames}
    timeCodesPerSecond = 24
    metersPerUnit = 1
    upAxis = "Y"
    renderSettingsPrimPath = "/Render/Settings"
)

def Xform "World"
{{
    def "Asset" (
        prepend references = @{rel}@
    )
    {{
        over "mtl"
        {{
            over "STAF"
            {{
                float inputs:staf:time.timeSamples = {{
{times}
                }}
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
        normal3f[] normals = [(0, 0, 1), (0, 0, 1), (0, 0, 1), (0, 0, 1)] (
            interpolation = "vertex"
        )
        texCoord2f[] primvars:st = [(0, 0), (1, 0), (1, 1), (0, 1)] (
            interpolation = "vertex"
        )
        uniform token subdivisionScheme = "none"
        rel material:binding = </World/Asset/mtl/STAF>
    }}

    def DistantLight "Sun"
    {{
        float inputs:angle = 0.53
        float inputs:intensity = 3
        bool inputs:normalize = 1
        float3 xformOp:rotateXYZ = (-25, 15, 0)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    }}

    def Camera "Camera"
    {{
        float focalLength = {FOCAL}
        float horizontalAperture = {APERTURE}
        float verticalAperture = {APERTURE}
        float2 clippingRange = ({distance / 4:.6g}, {distance * 4:.6g})
        double3 xformOp:translate = (0, 0, {distance:.6g})
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
}}

def Scope "Render"
{{
    def RenderSettings "Settings"
    {{
        rel camera = </World/Camera>
        int2 resolution = ({image}, {image})
    }}
}}
''')
    return path


class Row:
    """One process at one size: its stages' figures, as they run."""

    def __init__(self, process: str, size: int):
        self.process, self.size = process, size
        self.name = f"{process}_{size}"
        self.stages: dict[str, dict] = {}
        self.asset_bytes: int | None = None
        self.extra: dict = {}

    def run(self, stage: str, argv_or_args, *, timeout: float, staf: bool = True,
            needs: tuple[str, ...] = ()) -> Measured | None:
        """Run and record one stage; None when it failed or was skipped (a stage it
        ``needs`` failed)."""
        for need in needs:
            if not self.stages.get(need, {}).get("ok"):
                self.stages[stage] = {"ok": False, "skipped": True,
                                      "error": f"skipped: {STAGE_NAMES.get(need, need)} "
                                               "did not run"}
                return None
        if staf:
            done = staf_process(ROOT, *argv_or_args, timeout=timeout)
        else:
            done = measure(argv_or_args, cwd=ROOT, timeout=timeout)
        record = {"ok": done.returncode == 0, "seconds": round(done.seconds, 3),
                  "peak_rss_mib": round(done.peak_mib, 1),
                  "argv": (["staf", *map(str, argv_or_args)] if staf else done.argv)}
        if done.returncode:
            record["error"] = (f"timed out after {timeout:g} s" if done.returncode == -9
                               else done.error_line())
            record["returncode"] = done.returncode
        self.stages[stage] = record
        status = "ok" if record["ok"] else f"FAILED: {record['error']}"
        print(f"  {self.name} {STAGE_NAMES.get(stage, stage)}: {done.seconds:.1f} s, "
              f"{done.peak_mib:.0f} MiB ({status})", flush=True)
        return done if record["ok"] else None

    def ratios(self) -> dict:
        """Each figure against the issue's limit and goals (None where a goal does not
        apply or the stage did not run)."""
        def seconds(stage):
            s = self.stages.get(stage, {})
            return s.get("seconds") if s.get("ok") else None

        peaks = {k: v["peak_rss_mib"] for k, v in self.stages.items() if "peak_rss_mib" in v}
        worst = max(peaks, key=peaks.get) if peaks else None
        at_goal = self.size == GOAL_SIZE
        out = {"peak_stage": worst,
               "peak_of_limit": peaks[worst] / LIMIT_MIB if worst else None,
               "storm_of_goal": (seconds("storm") / GOALS["storm_s"]
                                 if seconds("storm") is not None else None)}
        for key, stage in (("synthesize_of_goal", "synthesize"),
                           ("publish_of_goal", "publish")):
            value = seconds(stage)
            out[key] = value / GOALS[f"{stage}_s"] if at_goal and value is not None else None
        out["asset_of_goal"] = (self.asset_bytes / GOALS["asset_bytes"]
                                if at_goal and self.asset_bytes is not None else None)
        return out

    def cell(self, stage: str) -> str:
        s = self.stages.get(stage)
        if s is None:
            return "–"
        if not s.get("ok"):
            return s["error"].replace("|", "/")[:160]
        return f"{s['seconds']:.1f} s, {s['peak_rss_mib']:.0f} MiB"

    def as_dict(self) -> dict:
        return {"process": self.process, "size": self.size, "stages": self.stages,
                "asset_bytes": self.asset_bytes, **self.extra, "ratios": self.ratios()}


def _json(done: Measured | None) -> dict:
    try:
        return json.loads(done.stdout) if done else {}
    except ValueError:
        return {}


def _folder_bytes(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())


def _stages(row: Row, model: Path, out: Path, timeout: float) -> Path | None:
    """Every stage after synthesize for one size's model; the published version folder
    (None when publishing failed)."""
    assets, renders = out / "assets", out / "renders" / row.name
    done = row.run("publish", ("publish", model, "--name", row.name, "--root", assets,
                               "--json"), timeout=timeout, needs=("synthesize",))
    version = Path(_json(done)["entry"]).parent if done else None
    if version is not None:
        row.asset_bytes = _folder_bytes(version)
        row.extra["version"] = str(version)
    row.run("verify", ("verify", version, "--json"), timeout=timeout, needs=("publish",))
    if version is not None:
        shot = write_shot(out / "shots" / row.name / "shot_1k.usda",
                          assets / row.name / f"{row.name}.usda", image=SHOT_IMAGE,
                          visible=2.0 * SHOT_IMAGE / SHOT_BOARD_PIXELS)
        done = row.run("trim", ("trim", assets / row.name, "--scene", shot, "--json"),
                       timeout=timeout, needs=("publish",))
        if done:
            trimmed = Path(_json(done)["entry"]).parent
            report = json.loads((trimmed / "report.json").read_text())["trim"]
            row.extra["trim"] = {
                "version": str(trimmed), "bytes": _folder_bytes(trimmed),
                "shape": report.get("shape"),
                "texels_per_pixel": report.get("resolution_from_cameras", {}).get(
                    "texels_per_pixel"),
                "resolution": report.get("resolution_from_cameras", {}).get("resolution")}
    else:
        row.run("trim", (), timeout=timeout, needs=("publish",))
    done = row.run("package", ("package", version, "--json"), timeout=timeout,
                   needs=("publish",))
    if done:
        row.extra["package_bytes"] = _json(done).get("bytes")
    (out / "work" / row.name).mkdir(parents=True, exist_ok=True)
    row.run("eval", ("eval", version, "--time", "0.5", "--out",
                     out / "work" / row.name / "eval_t0.5.exr"),
            timeout=timeout, needs=("publish",))
    done = row.run("storm", ("render", version, "--renderer", "storm", "--time", "0.5",
                             "--out", renders / "storm", "--json"),
                   timeout=timeout, needs=("publish",))
    if done:
        report = json.loads((renders / "storm" / "render.json").read_text())
        row.extra["storm"] = {"resolution": report["resolution"],
                              "frame_s": report["frames"][0]["seconds"],
                              "warnings": report["warnings"]}
    done = row.run("mitsuba", ("render", version, "--time", "0.5", "--out",
                               renders / "mitsuba", "--json"),
                   timeout=timeout, needs=("publish",))
    if done:
        report = json.loads((renders / "mitsuba" / "render.json").read_text())
        row.extra["mitsuba"] = {"resolution": report["resolution"], "spp": report["spp"],
                                "frame_s": report["frames"][0]["seconds"]}
    row.run("page", ("view", version, "--export", renders / "page", "--json"),
            timeout=timeout, needs=("publish",))
    done = row.run("page_load", (sys.executable, ROOT / "benchmarks" / "_page_load.py",
                                 renders / "page", renders / "page.png", "--size", "512"),
                   timeout=timeout, staf=False, needs=("page",))
    if done:
        row.extra["page_load"] = _json(done)
    if row.stages["page"].get("ok"):
        row.extra["page_bytes"] = _folder_bytes(renders / "page")
    return version


def _contact_sheet(row: Row, version: Path, out: Path, timeout: float) -> dict:
    """The Storm contact sheet at four global times, and the 1:1 crop (module
    docstring); what they are, with their stages' figures."""
    import numpy as np
    from PIL import Image

    from pipeline.render.shot import _contact_sheet as lay_out  # staf render's own helper
    from pipeline.render.shot import rendered_frames

    renders = out / "renders" / row.name
    result = {"asset": str(version)}
    done = row.run("storm_sheet", ("render", version, "--renderer", "storm", "--frames",
                                   "0:1:0.3333333333", "--out", renders / "storm_sheet",
                                   "--json"), timeout=timeout, needs=("publish",))
    if done:
        report = json.loads((renders / "storm_sheet" / "render.json").read_text())
        pngs = rendered_frames(renders / "storm_sheet", "png")
        images = [np.asarray(Image.open(p).convert("RGB")) for p in pngs]
        labels = [f"t {f['time_code']:.2f}" for f in report["frames"]]
        lay_out(images, labels, out / "storm_contact_sheet.png", columns=len(images))
        result["contact_sheet"] = {"png": str(out / "storm_contact_sheet.png"),
                                   "times": [f["time_code"] for f in report["frames"]],
                                   "resolution": report["resolution"],
                                   "frame_s": [f["seconds"] for f in report["frames"]]}
    side = min(CROP, row.size)
    shot = write_shot(out / "shots" / row.name / "closeup_1to1.usda",
                      out / "assets" / row.name / f"{row.name}.usda", image=side,
                      visible=2.0 * side / row.size)
    done = row.run("storm_crop", ("render", shot, "--renderer", "storm", "--time", "2.5",
                                  "--out", renders / "storm_crop", "--json"),
                   timeout=timeout, needs=("publish",))
    if done:
        (png,) = rendered_frames(renders / "storm_crop", "png")
        shutil.copyfile(png, out / "storm_crop_1to1.png")
        result["crop"] = {"png": str(out / "storm_crop_1to1.png"), "pixels": [side, side],
                          "texels_across": side, "staf_time": 0.5}
    return result


def _ratio(value) -> str:
    return "–" if value is None else f"{value:.2f}"


def _markdown(args, rows: list[Row], samples: dict, sheet: dict) -> list[str]:
    lines = [f"bench_studio.py{' --smoke' if args.smoke else ''}: processes "
             f"{','.join(args.processes)}, sizes {','.join(map(str, args.sizes))}, "
             f"{args.frames} frames; every stage a new process (wall time, peak RSS)", ""]
    for process, sample in samples.items():
        parts = [f"{k} {v['seconds']:.1f} s, {v['peak_rss_mib']:.0f} MiB" if v.get("ok")
                 else f"{k}: {v.get('error')}" for k, v in sample.items()]
        lines.append(f"- {process} sample ({args.sizes[0]}^2, {args.frames} frames): "
                     + "; ".join(parts))
    lines += ["", "| process | size | " + " | ".join(STAGE_NAMES.get(s, s) for s in STAGES)
              + " | asset |", "|---|---:|" + "---|" * (len(STAGES) + 1)]
    for row in rows:
        cells = [row.cell(s) if (s != "synthesize" or row.size != args.sizes[0])
                 else "(the fitted sample)" for s in STAGES]
        asset = "–" if row.asset_bytes is None else f"{row.asset_bytes / 1e6:.1f} MB"
        lines.append(f"| {row.process} | {row.size}^2 | " + " | ".join(cells)
                     + f" | {asset} |")
    lines += ["", f"Against the issue's figures (a ratio above 1 misses): peak RSS / "
              f"{LIMIT_MIB:.0f} MiB (the largest stage), synthesize / "
              f"{GOALS['synthesize_s']:.0f} s, publish / {GOALS['publish_s']:.0f} s and "
              f"asset / {GOALS['asset_bytes'] / 1e6:.0f} MB at {GOAL_SIZE}^2, Storm's "
              f"first frame / {GOALS['storm_s']:.0f} s", "",
              "| process | size | peak / 4 GiB | synthesize / 300 s | publish / 60 s | "
              "asset / 60 MB | Storm / 10 s | trimmed maps |", "|---|---:|---|---|---|---|---|---|"]
    for row in rows:
        r = row.ratios()
        peak = "–" if r["peak_stage"] is None else \
            f"{r['peak_of_limit']:.2f} ({STAGE_NAMES.get(r['peak_stage'], r['peak_stage'])})"
        trim = row.extra.get("trim", {}).get("shape")
        lines.append(f"| {row.process} | {row.size}^2 | {peak} | "
                     f"{_ratio(r['synthesize_of_goal'])} | {_ratio(r['publish_of_goal'])} | "
                     f"{_ratio(r['asset_of_goal'])} | {_ratio(r['storm_of_goal'])} | "
                     f"{'–' if not trim else 'x'.join(map(str, trim[::-1]))} |")
    if sheet:
        lines.append("")
        for key in ("storm_sheet", "storm_crop"):
            s = sheet.get("stages", {}).get(key)
            if s:
                lines.append(f"- {key.replace('_', ' ')}: "
                             + (f"{s['seconds']:.1f} s, {s['peak_rss_mib']:.0f} MiB"
                                if s.get("ok") else s["error"]))
        if "contact_sheet" in sheet:
            lines.append(f"- Storm contact sheet of {sheet['asset']} at global times "
                         + ", ".join(f"{t:.2f}" for t in sheet["contact_sheet"]["times"])
                         + ": storm_contact_sheet.png")
        if "crop" in sheet:
            lines.append(f"- 1:1 crop ({sheet['crop']['pixels'][0]} pixels across "
                         f"{sheet['crop']['texels_across']} texels, t 0.5): "
                         "storm_crop_1to1.png")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", help="texels a side, comma-separated; the first is the "
                        "fitted sample's (default 400,1024,2048,4096)")
    parser.add_argument("--processes", help="comma-separated (default rusting,drying)")
    parser.add_argument("--frames", type=int, help="the sample's frames (default 30)")
    parser.add_argument("--out", type=Path, default=Path("build/bench-studio"))
    parser.add_argument("--timeout", type=float, default=3600.0,
                        help="seconds a command may run before it is killed (default 3600)")
    parser.add_argument("--smoke", action="store_true",
                        help="rusting at 48 and 96 squared over 6 frames (module docstring)")
    args = parser.parse_args(argv)
    for name, full, smoke in (("sizes", "400,1024,2048,4096", "48,96"),
                              ("processes", "rusting,drying", "rusting"),
                              ("frames", 30, 6)):
        if getattr(args, name) is None:
            setattr(args, name, smoke if args.smoke else full)
    args.sizes = [int(v) for v in str(args.sizes).split(",")]
    args.processes = [p.strip() for p in args.processes.split(",") if p.strip()]
    if args.sizes != sorted(set(args.sizes)):
        parser.error("--sizes: increasing, each once (the first is the fitted sample's)")
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    for owned in ("assets", "renders", "shots", "work"):
        shutil.rmtree(out / owned, ignore_errors=True)
    for owned in ("storm_contact_sheet.png", "storm_crop_1to1.png"):
        (out / owned).unlink(missing_ok=True)
    rows, samples, sheet = [], {}, {}
    print(f"bench_studio: {args.processes} at {args.sizes}, {args.frames} frames", flush=True)
    for process in args.processes:
        work = out / "work" / process
        base = Row(process, args.sizes[0])
        tsv, model = work / "tsv", work / f"model_{args.sizes[0]}"
        base.run("synth", ("synth", "--process", process, "--size", args.sizes[0],
                           "--frames", args.frames, "--out", tsv), timeout=args.timeout)
        base.run("fit", ("fit", "staf", tsv, "--out", model), timeout=args.timeout,
                 needs=("synth",))
        samples[process] = {"synth": base.stages.pop("synth"), "fit": base.stages.pop("fit")}
        base.stages["synthesize"] = {"ok": samples[process]["fit"]["ok"],
                                     "error": "skipped: the sample's fit did not run",
                                     "sample": True}
        if base.stages["synthesize"]["ok"]:
            del base.stages["synthesize"]["error"]
        for size in args.sizes:
            row = base if size == args.sizes[0] else Row(process, size)
            size_model = model
            if row is not base:
                size_model = work / f"model_{size}"
                if samples[process]["fit"]["ok"]:
                    row.run("synthesize", ("edit", "synthesize", model, "--size",
                                           f"{size}x{size}", "--seed", "1", "--out",
                                           size_model), timeout=args.timeout)
                else:
                    row.stages["synthesize"] = {"ok": False, "skipped": True, "error":
                                                "skipped: the sample's fit did not run"}
            version = _stages(row, size_model, out, args.timeout)
            rows.append(row)
            if process == args.processes[0] and size == args.sizes[-1] and version:
                sheet = _contact_sheet(row, version, out, args.timeout)
                sheet["stages"] = {k: row.stages.pop(k) for k in ("storm_sheet", "storm_crop")
                                   if k in row.stages}
    failures = [f"{r.name} {STAGE_NAMES.get(s, s)}: {v['error']}" for r in rows
                for s, v in r.stages.items() if not v.get("ok")]
    failures += [f"{p} {k}: {v['error']}" for p, sample in samples.items()
                 for k, v in sample.items() if not v.get("ok")]
    failures += [f"contact sheet {k}: {v['error']}" for k, v in sheet.get("stages", {}).items()
                 if not v.get("ok")]
    result = {"smoke": args.smoke, "sizes": args.sizes, "processes": args.processes,
              "frames": args.frames,
              "limits": {"peak_rss_mib": LIMIT_MIB, **GOALS, "goal_size": GOAL_SIZE},
              "shot": {"image": SHOT_IMAGE, "board_pixels": SHOT_BOARD_PIXELS},
              "samples": samples, "rows": [r.as_dict() for r in rows],
              "contact_sheet": sheet, "failures": failures}
    (out / "bench_studio.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = _markdown(args, rows, samples, sheet)
    if failures:
        lines += ["", f"{len(failures)} failed:"] + [f"- {f}" for f in failures]
    (out / "bench_studio.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines), flush=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
