"""Benchmark: a thousand props weathering differently from one asset (issue 19).

Usage::

    .venv/bin/python benchmarks/bench_instances.py [--out DIR] [--count N] [--frames N]
                                                   [--res WxH] [--spp N] [--quick]
                                                   [--smoke]

Everything runs through the commands a user types, each in its own process:

1. A ``--texels`` square (default 6x6) cut from a 96x96 synthetic rusting
   sample is published: few texels, so that the full shot's camera sees each
   over about four pixels and a texel can be checked on its own, and smooth
   from texel to texel (0.5-1.5% apart, as a capture at the paper's resolution
   is), so that the renderers' filtering of the maps moves a texel centre's
   colour by much less than the 1% checked; ``staf scatter`` writes a shot of
   ``--count`` instances (rates 0.5-1.5, offsets -0.3-0.3, seeded) over
   ``--frames`` frames, and a one-prop shot (``--count 1``) from the same asset.
2. ``staf render`` renders both shots in Mitsuba (``--spp``) and Storm at
   ``--res`` over every frame: seconds per frame (the first apart: it builds
   the scene and compiles), the whole command's wall time, and the peak memory
   of the render process and of its children (Storm's worker).
3. **Per-instance colour.** For 20 random instances, one random interior texel
   each: ``staf eval ASSET --time t --time-scale rate --time-offset offset``
   (the CLI's own code, run in this process) gives the texel's parameters at
   the instance's ``t'`` at every frame; through the paper's BRDF under the
   shot's sun and seen from its camera, that is the radiance the renderers must
   show at the texel's centre (read from the frame bilinearly at its projected
   position). The relative difference per channel (largest of the three), and
   the same against the shot's plain ``t`` (what a renderer ignoring the
   primvars would show).
4. **A painted ramp.** The board of ``pipeline.render.texel_check`` at 4 pixels
   per texel with a per-vertex ``staf_timeOffset`` ramp 0 -> 0.5 across it:
   every pixel against the model at its own ``t + ramp(u)`` (factor maps
   filtered bilinearly, as every renderer does), in Mitsuba and Storm.

5. **Trimming with instances.** The shot retimed to see only t in [0.4, 0.5],
   trimmed by ``staf trim --scene``: the time range kept against every
   instance's t' over the frames, and the shot through the trimmed version
   against the full asset (first, middle and last frame; Mitsuba and Storm).

Writes ``bench_instances.json``, ``bench_instances.md`` (the lines it prints),
``contact_sheet.png`` (Mitsuba above Storm at five frames) and ``animation.gif`` (side
by side) to ``--out`` (default ``build/bench-instances``).

``--smoke``: ``--count 20 --frames 3 --res 256x144``, everything else as above (the
same asset, spp and commands, every section; about 40 s on the 2-core machine; the
suite runs it). Its camera sees a texel over about 4.5 pixels (the full run's: 3.7)
and all 20 checked instances are there, so the colour, ramp and trim figures are
computed as in the full run; the seconds and the instancing ratios mean little at
20 instances and 256x144.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: Runs ``staf ARGS`` in a fresh interpreter and reports its own and its children's peak
#: resident memory (kB, Linux ru_maxrss) on the last line of stderr.
_MEASURED = ("import json, resource, sys\n"
             "from pipeline.cli import main\n"
             "rc = main(sys.argv[1:])\n"
             "own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
             "kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss\n"
             "print(json.dumps({'self_kb': own, 'children_kb': kids}), file=sys.stderr)\n"
             "sys.exit(rc)\n")
CHECKED_INSTANCES = 20


#: Side of the synthetic sample the benchmark's asset is cut from.
SOURCE_TEXELS = 96


def cut_sample(texels: int, seed: int = 19):
    """A ``texels`` x ``texels`` window from the middle of a synthetic rusting sample of
    :data:`SOURCE_TEXELS`: a :class:`~pipeline.core.staf.StafModel`."""
    import dataclasses

    from pipeline.core.synthetic import make_truth

    full = make_truth("rusting", (SOURCE_TEXELS, SOURCE_TEXELS), seed=seed)
    start = (SOURCE_TEXELS - texels) // 2
    window = (slice(start, start + texels), slice(start, start + texels))
    return dataclasses.replace(full, **{
        name: getattr(full, name)[window] for name in ("A", "D", "R", "O", "confidence",
                                                       "valid", "identifiable", "labels")
        if getattr(full, name) is not None})


def staf(*args, measured: bool = False) -> dict:
    """Run ``staf ARGS``; its wall time (and peak memory when ``measured``)."""
    command = [sys.executable, "-c", _MEASURED, *map(str, args)] if measured else \
        [sys.executable, "-m", "pipeline", *map(str, args)]
    start = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"staf {' '.join(map(str, args))} failed:\n{done.stderr[-2000:]}")
    out = {"seconds": seconds, "stdout": done.stdout}
    if measured:
        out.update(json.loads(done.stderr.strip().splitlines()[-1]))
    return out


def render_shot(shot: Path, out: Path, renderer: str, frames: int, resolution, spp: int):
    run = staf("render", shot, "--out", out, "--frames", f"1:{frames}:1", "--renderer",
               renderer, "--res", f"{resolution[0]}x{resolution[1]}", "--spp", spp,
               "--overwrite", measured=True)
    from pipeline.core.exr import read_exr_channels

    report = json.loads((out / "render.json").read_text())
    per_frame = [f["seconds"] for f in report["frames"]]
    alpha = read_exr_channels(out / report["frames"][0]["file"], ("A",))
    return {"renderer": report["renderer"], "command_s": round(run["seconds"], 2),
            "first_frame_s": per_frame[0],
            "frame_s_median": float(np.median(per_frame[1:])) if frames > 1 else None,
            "covered": float((alpha > 0.5).mean()),  # share of pixels that shade a prop
            "peak_rss_mb": round(run["self_kb"] / 1024, 1),
            "children_peak_rss_mb": round(run["children_kb"] / 1024, 1),
            "warnings": report["warnings"]}


def _camera(shot: Path, resolution):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(shot))
    gf = UsdGeom.Camera(stage.GetPrimAtPath("/Shot/Camera")).GetCamera(1.0)
    eye = np.array(gf.transform.ExtractTranslation(), np.float64)
    scale = resolution[0] * gf.focalLength / gf.horizontalAperture
    positions = np.array(UsdGeom.PointInstancer(stage.GetPrimAtPath("/Shot/Props"))
                         .GetPositionsAttr().Get(), np.float64)
    return eye, scale, positions


def _bilinear(image: np.ndarray, x: float, y: float) -> np.ndarray:
    """``image`` at continuous pixel position (x, y) (pixel centres at half integers)."""
    x, y = x - 0.5, y - 0.5
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0
    patch = image[y0:y0 + 2, x0:x0 + 2].astype(np.float64)
    return (patch[0, 0] * (1 - fx) * (1 - fy) + patch[0, 1] * fx * (1 - fy)
            + patch[1, 0] * (1 - fx) * fy + patch[1, 1] * fx * fy)


def instance_colours(layer: Path, shot: Path, summary: dict, frames_dir: dict, frames: int,
                     resolution, work: Path, seed: int = 19) -> dict:
    """Section 3: each renderer's colour at 20 instances' texels against ``staf eval``."""
    from pipeline.cli import main
    from pipeline.core.brdf import rho_normalized
    from pipeline.core.exr import read_exr_channels
    from pipeline.core.params import PARAMETER_NAMES
    from pipeline.core.shading.usd_material import read_asset
    from pipeline.render.scatter import SUN_DIRECTION
    from pipeline.render.shot import rendered_frames

    model = read_asset(layer)
    rows, cols = model.shape
    eye, scale, positions = _camera(shot, resolution)
    width, height = resolution
    rng = np.random.default_rng(seed)
    chosen = rng.choice(summary["count"], min(CHECKED_INSTANCES, summary["count"]),
                        replace=False)
    texels = np.stack([rng.integers(1, rows - 1, len(chosen)),
                       rng.integers(1, cols - 1, len(chosen))], 1)
    half_height = rows / cols
    rates, offsets = np.array(summary["rates"]), np.array(summary["offsets"])
    images = {r: [read_exr_channels(f, tuple("RGB")) for f in rendered_frames(d)][:frames]
              for r, d in frames_dir.items()}
    errors = {r: [] for r in images}
    plain = {r: [] for r in images}
    samples, texel_pixels = [], []
    for i, (r, c) in zip(chosen, texels, strict=True):
        point = positions[i] + [-1 + (c + 0.5) * 2 / cols,
                                half_height - (r + 0.5) * 2 * half_height / rows, 0.0]
        depth = eye[2] - point[2]
        x = width / 2 + (point[0] - eye[0]) / depth * scale
        y = height / 2 - (point[1] - eye[1]) / depth * scale
        wo = (eye - point) / np.linalg.norm(eye - point)
        texel_pixels.append(2 / cols / depth * scale)  # a texel's width on screen

        def radiance(params, wo=wo):
            return rho_normalized(params[None, :3], params[None, 3], params[None, 4],
                                  SUN_DIRECTION[None], wo[None])[0] / np.pi * SUN_DIRECTION[2]

        for k in range(frames):
            t = k / (frames - 1)
            out = work / f"eval_{i}_{k}.exr"
            command = ["eval", str(layer), "--time", repr(t), "--time-scale",
                       repr(float(rates[i])), "--time-offset", repr(float(offsets[i])),
                       "--out", str(out), "--overwrite"]
            with contextlib.redirect_stdout(io.StringIO()):  # it prints the file it wrote
                assert main(command) == 0
            params = np.stack([read_exr_channels(out, (n,))[r, c, 0] for n in PARAMETER_NAMES])
            out.unlink()
            expected = radiance(params)
            at_t = radiance(np.clip(model.evaluate(t)[r, c], 1e-4, None))
            for renderer, frame_images in images.items():
                shown = _bilinear(frame_images[k], x, y)
                errors[renderer].append(float(np.max(np.abs(shown - expected) / expected)))
                plain[renderer].append(float(np.max(np.abs(shown - at_t) / at_t)))
            samples.append({"instance": int(i), "texel": [int(r), int(c)], "frame": k + 1,
                            "t": t, "t_effective": float(rates[i] * t + offsets[i])})
    out = {"instances": [int(i) for i in chosen], "samples": len(samples),
           "pixels_per_texel": float(np.median(texel_pixels))}
    for renderer in images:
        e, p = np.array(errors[renderer]), np.array(plain[renderer])
        out[renderer] = {"max": float(e.max()), "mean": float(e.mean()),
                         "p95": float(np.percentile(e, 95)),
                         "within_1pct": float((e <= 0.01).mean()),
                         "at_plain_t_beyond_1pct": float((p > 0.01).mean())}
    return out


def ramp_board(layer: Path, work: Path, spp: int) -> dict:
    """Section 4: a per-vertex timeOffset ramp on the texel-check board."""
    from pxr import Sdf, Usd, UsdGeom

    from pipeline.core.exr import read_exr_channels
    from pipeline.core.shading.usd_material import read_asset
    from pipeline.render.shot import rendered_frames
    from pipeline.render.texel_check import board_shot, interpolated_radiance

    model = read_asset(layer)
    rows, cols = model.shape
    k, ramp, times = 4, 0.5, (0.0, 0.5, 1.0)
    shot = board_shot(layer, work / "ramp.usda", (rows, cols), times)
    stage = Usd.Stage.Open(str(shot))
    mesh = stage.GetPrimAtPath("/Check/Board")
    xs = np.array(UsdGeom.Mesh(mesh).GetPointsAttr().Get())[:, 0]
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "staf_timeOffset", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
        (ramp * (xs - xs.min()) / np.ptp(xs)).astype(np.float32).tolist())
    stage.GetRootLayer().Save()
    u = (np.arange(k * cols) + 0.5) / (k * cols)
    out = {"texels": [rows, cols], "pixels_per_texel": k, "ramp": ramp}
    for renderer in ("mitsuba", "storm"):
        frames = work / f"ramp_{renderer}"
        staf("render", shot, "--out", frames, "--frames", "0:1:0.5", "--renderer", renderer,
             "--res", f"{k * cols}x{k * rows}", "--spp", spp, "--overwrite")
        rel = []
        for t, file in zip(times, rendered_frames(frames), strict=True):
            image = read_exr_channels(file, tuple("RGB"))
            expected = np.stack([interpolated_radiance(model, t + ramp * uj, k)[:, j]
                                 for j, uj in enumerate(u)], 1)
            rel.append(np.abs(image - expected).max(-1) / expected.max(-1))
        rel = np.stack(rel)
        out[renderer] = {"mean": float(rel.mean()), "p95": float(np.percentile(rel, 95)),
                         "max": float(rel.max())}
    return out


def trimmed_window(layer: Path, shot: Path, summary: dict, frames: int, resolution, spp: int,
                   work: Path, window=(0.4, 0.5)) -> dict:
    """Section 5: the shot seeing only ``window`` of global time, trimmed with ``staf
    trim``: the kept time range against every instance's t', and the shot rendered
    through the trimmed version against the full asset."""
    from pxr import Usd

    from pipeline.core.exr import read_exr_channels
    from pipeline.core.shading.usd_material import read_asset
    from pipeline.render.shot import rendered_frames

    stage = Usd.Stage.Open(str(shot))
    time = stage.GetPrimAtPath("/Shot/Asset/mtl/STAF").GetAttribute("inputs:staf:time")
    times = np.linspace(*window, frames)
    for frame, t in enumerate(times, 1):
        time.Set(float(t), frame)
    stage.GetRootLayer().Export(str(work / "window.usda"))
    # As the shot holds them (float32 primvars), as every renderer reads them.
    rates, offsets = (np.array(summary[k], np.float32).astype(np.float64)
                      for k in ("rates", "offsets"))
    reached = rates[:, None] * times.astype(np.float32) + offsets[:, None]
    texels = max(read_asset(layer).shape)
    run = staf("trim", layer, "--scene", work / "window.usda", "--resolution", texels, "--json")
    entry = Path(json.loads(run["stdout"])["entry"])
    report = json.loads((entry.parent / "report.json").read_text())["trim"]
    text = (work / "window.usda").read_text()
    full_ref = text.split("prepend references = @")[1].split("@")[0]
    (work / "window_trimmed.usda").write_text(text.replace(full_ref, str(entry)))
    kept = {name: p.get("J_kept") for name, p in report["parameters"].items()}
    out = {"window": list(window), "t_effective": [float(reached.min()), float(reached.max())],
           "time_range_kept": report["time_range"], "trim_seconds": round(run["seconds"], 2),
           "samples_kept": {n: p["kept_samples"] for n, p in report["parameters"].items()},
           "samples": {n: p["samples"] for n, p in report["parameters"].items()},
           "J_kept": kept, "bytes": {}}
    for name, version in (("full", Path(layer).parent), ("trimmed", entry.parent)):
        out["bytes"][name] = sum(f.stat().st_size for f in version.rglob("*") if f.is_file())
    picks = f"1:{frames}:{max(1, (frames - 1) // 2)}"
    for renderer in ("mitsuba", "storm"):
        images = {}
        for name in ("window", "window_trimmed"):
            frames_dir = work / f"{name}_{renderer}"
            staf("render", work / f"{name}.usda", "--out", frames_dir, "--frames", picks,
                 "--renderer", renderer, "--res", f"{resolution[0]}x{resolution[1]}", "--spp",
                 spp, "--overwrite")
            images[name] = np.stack([read_exr_channels(f, tuple("RGB")) for f in
                                     rendered_frames(frames_dir)])
        full, cut = images["window"], images["window_trimmed"]
        out[renderer] = {"frames": len(full),
                         "max_difference_of_peak": float(np.abs(cut - full).max() / full.max())}
    return out


def sheets(dirs: dict, frames: int, out: Path, width: int = 480) -> None:
    """Contact sheet (Mitsuba above Storm at five frames) and a side-by-side GIF."""
    from PIL import Image

    from pipeline.render.shot import rendered_frames

    def frame(renderer, k):
        image = Image.open(rendered_frames(dirs[renderer], "png")[k]).convert("RGB")
        return image.resize((width, round(width * image.height / image.width)),
                            Image.Resampling.LANCZOS)

    picks = sorted({round(x) for x in np.linspace(0, frames - 1, 5)})
    h = frame("mitsuba", 0).height
    sheet = Image.new("RGB", (width * len(picks), 2 * h))
    for j, k in enumerate(picks):
        for row, renderer in enumerate(("mitsuba", "storm")):
            sheet.paste(frame(renderer, k), (j * width, row * h))
    sheet.save(out / "contact_sheet.png")
    pairs = []
    for k in range(frames):
        pair = Image.new("RGB", (2 * width, h))
        pair.paste(frame("mitsuba", k), (0, 0))
        pair.paste(frame("storm", k), (width, 0))
        pairs.append(pair)
    pairs[0].save(out / "animation.gif", save_all=True, append_images=pairs[1:], loop=0,
                  duration=125)


def scene_read_seconds(shot: Path, repeats: int = 5) -> float:
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.usd_scene import read_scene

    stage = open_stage(shot)
    read_scene(stage, 1.0)
    times = []
    for k in range(repeats):
        start = time.perf_counter()
        read_scene(stage, float(k + 1))
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/bench-instances"))
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--res", default="1280x720")
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--texels", type=int, default=6)
    parser.add_argument("--quick", action="store_true",
                        help="100 instances over 6 frames at 640x360 (about 100 s)")
    parser.add_argument("--smoke", action="store_true",
                        help="20 instances over 3 frames at 256x144 (the suite runs it)")
    args = parser.parse_args(argv)
    if args.quick:
        args.count, args.frames, args.res, args.texels = 100, 6, "640x360", 4
    if args.smoke:
        args.count, args.frames, args.res = 20, 3, "256x144"
    resolution = tuple(int(v) for v in args.res.split("x"))
    out = args.out.resolve()
    shutil.rmtree(out, ignore_errors=True)
    work = out / "work"
    work.mkdir(parents=True)
    os.environ.setdefault("PYTHONPATH", str(ROOT))
    lines = []

    def say(line: str) -> None:
        lines.append(line)
        print(line, flush=True)

    if args.smoke:
        say(f"smoke: {args.count} instances, {args.frames} frames at {args.res}, "
            f"{args.texels}x{args.texels} texels, {args.spp} spp: every section runs as in "
            "the full run; the seconds and instancing ratios mean little at this size")
    cut_sample(args.texels).write(work / "model")
    published = staf("publish", work / "model", "--name", "rust", "--root", work / "assets",
                     "--json")
    layer = Path(json.loads(published["stdout"])["entry"])
    results = {"count": args.count, "frames": args.frames, "resolution": list(resolution),
               "spp": args.spp, "texels": [args.texels, args.texels], "smoke": args.smoke,
               "renders": {}}
    shots = {}
    for name, count in (("props", args.count), ("one", 1)):
        shot = work / f"{name}.usda"
        run = staf("scatter", layer, "--out", shot, "--count", count, "--rate-range",
                   "0.5:1.5", "--offset-range=-0.3:0.3", "--seed", 19, "--frames",
                   args.frames, "--json")
        shots[name] = (shot, json.loads(run["stdout"]))
        results[f"read_scene_s_{name}"] = scene_read_seconds(shot)
    dirs = {}
    for name, (shot, _) in shots.items():
        for renderer in ("mitsuba", "storm"):
            frames_dir = out / f"{name}_{renderer}"
            report = render_shot(shot, frames_dir, renderer, args.frames, resolution,
                                 args.spp)
            results["renders"][f"{name}/{renderer}"] = report
            say(f"{name:>5} {renderer:>7}: first frame {report['first_frame_s']:.2f} s, "
                f"then {report['frame_s_median']:.2f} s/frame, command "
                f"{report['command_s']:.1f} s, peak RSS {report['peak_rss_mb']:.0f} MB "
                f"(children {report['children_peak_rss_mb']:.0f} MB)")
            if name == "props":
                dirs[renderer] = frames_dir
    for renderer in ("mitsuba", "storm"):
        many, one = (results["renders"][f"{n}/{renderer}"] for n in ("props", "one"))
        ratio = many["frame_s_median"] / one["frame_s_median"]
        shaded = ratio * one["covered"] / many["covered"]
        results[f"instancing_cost_{renderer}"] = {"per_frame": ratio,
                                                  "per_shaded_pixel": shaded}
        say(f"{renderer}: {args.count} instances / one prop: {ratio:.2f}x per frame, "
            f"{shaded:.2f}x per shaded pixel (props cover {many['covered']:.0%} of the "
            f"frame, the one prop {one['covered']:.0%})")
    shot, summary = shots["props"]
    results["colours"] = instance_colours(layer, shot, summary, dirs, args.frames,
                                          resolution, work)
    for renderer in ("mitsuba", "storm"):
        c = results["colours"][renderer]
        say(f"{renderer}: {results['colours']['samples']} (instance, frame) texels "
            f"({results['colours']['pixels_per_texel']:.1f} pixels wide) against staf eval "
            f"at t': max {c['max']:.4f}, p95 {c['p95']:.4f}, mean {c['mean']:.4f}; "
            f"within 1%: {c['within_1pct']:.1%}; at the plain t, beyond 1%: "
            f"{c['at_plain_t_beyond_1pct']:.1%}")
    results["ramp"] = ramp_board(layer, work, args.spp)
    for renderer in ("mitsuba", "storm"):
        r = results["ramp"][renderer]
        say(f"{renderer}: ramp board per pixel against t + ramp(u): mean {r['mean']:.4f}, "
            f"p95 {r['p95']:.4f}, max {r['max']:.4f}")
    results["trim"] = trimmed_window(layer, shot, summary, args.frames, resolution, args.spp,
                                     work)
    trimmed = results["trim"]
    say(f"trim of the shot over t in {trimmed['window']}: instances reach t' in "
        f"[{trimmed['t_effective'][0]:.4f}, {trimmed['t_effective'][1]:.4f}], kept "
        f"[{trimmed['time_range_kept'][0]:.4f}, {trimmed['time_range_kept'][1]:.4f}]; "
        f"Kd samples {trimmed['samples_kept']['Kd.R']}/{trimmed['samples']['Kd.R']}; "
        f"trimmed against full, largest difference / peak: Mitsuba "
        f"{trimmed['mitsuba']['max_difference_of_peak']:.2e}, Storm "
        f"{trimmed['storm']['max_difference_of_peak']:.2e}")
    sheets(dirs, args.frames, out)
    (out / "bench_instances.json").write_text(json.dumps(results, indent=1) + "\n")
    (out / "bench_instances.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'bench_instances.json'}, bench_instances.md, contact_sheet.png, "
          "animation.gif")
    return 0


if __name__ == "__main__":
    sys.exit(main())
