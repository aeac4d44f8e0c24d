"""Benchmark: one look in Storm, MaterialX GLSL and Mitsuba, error against run time (issue 15).

Usage::

    .venv/bin/python benchmarks/bench_storm.py [--out DIR] [--quick]

Mitsuba (the exact BSDF, path traced, 64 spp) is the reference throughout.

1. **Lobe sweep.** A board tiled with uniform materials, sigma in
   {0.02 ... 0.6} x Ks in {0, 1, 10, 30} (Kd 0.3), under a normalized sun at
   incidence 0-75 degrees and seen in perspective from the mirror direction
   (light and camera animated together: one frame per incidence). Per
   (sigma, incidence, Ks): Storm's mean ratio to Mitsuba and the mean and 95th
   percentile of the per-pixel relative difference over the tile's interior,
   for the library network (the exact lobe in GLSL) and for the stdlib
   variant (the flattened network: GGX-mapped lobe, image nodes); and, from
   Mitsuba's AOVs, the exact BRDF at each pixel's centre against each
   renderer (shading against pixel footprint) and the GGX mapping alone
   against it (what the stdlib lobe costs without Storm's texture sampling).
2. **Textured fitted assets.** A rusting and a drying sample fitted by
   ``staf fit staf`` and published, on the lookdev sphere
   (:func:`pipeline.render.crosscheck.crosscheck`) at t = 0, 0.5, 1 and 1.25:
   Storm and MaterialX GLSL against Mitsuba.
3. **Run time.** Seconds per frame of each choice on the full lookdev scene
   at 512x512: Storm with the library network, Storm with the stdlib
   variant, MaterialX GLSL, Mitsuba at 64 spp; and a contact sheet Storm |
   Mitsuba | GLSL of the lookdev scene at the four times.

Writes ``bench_storm.json``, ``table.txt`` and ``contact_sheet.png`` to ``--out``
(default ``build/bench-storm``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

SIGMAS = (0.02, 0.05, 0.1, 0.2, 0.4, 0.6)
KS = (0.0, 1.0, 10.0, 30.0)
INCIDENCES = (0, 15, 30, 45, 60, 75)
TILE = 8  # texels per tile side
KD = 0.3


def _tiled_asset(root: Path, sigmas, ks_values) -> Path:
    from pipeline.core.synthetic import static_sample
    from pipeline.publish.asset import publish

    p = np.zeros((len(ks_values) * TILE, len(sigmas) * TILE, 5))
    p[..., :3] = KD
    for r, ks in enumerate(ks_values):
        for c, sigma in enumerate(sigmas):
            tile = (slice(r * TILE, (r + 1) * TILE), slice(c * TILE, (c + 1) * TILE))
            p[(*tile, 3)] = ks
            p[(*tile, 4)] = sigma
    static_sample(p).write(root / "tiles_model")
    return publish(root / "tiles_model", "tiles", root / "assets")


def _sweep_shot(path: Path, layer: Path, aspect: float, incidences, *, variant: str) -> Path:
    """The board under a sun at each incidence (frame i), seen from the mirror direction."""
    from pxr import Gf, Usd, UsdGeom, UsdLux, UsdShade

    from pipeline.render.lookdev import board, define_mesh, look_at

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(len(incidences) - 1)
    asset = stage.DefinePrim("/World/Tiles")
    asset.GetReferences().AddReference(str(layer))
    material = stage.GetPrimAtPath("/World/Tiles/mtl/STAF")
    material.GetVariantSet("stafNetwork").SetVariantSelection(variant)
    define_mesh(stage, "/World/Board", board(1.0 / aspect), UsdShade.Material(material))
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(1.0)
    sun.CreateNormalizeAttr(True)
    sun_op = sun.AddTransformOp()
    camera = UsdGeom.Camera.Define(stage, "/World/Camera")
    camera.CreateFocalLengthAttr(50.0)
    camera.CreateHorizontalApertureAttr(24.0)
    camera.CreateVerticalApertureAttr(24.0 / aspect)
    camera.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100.0))
    camera_op = camera.AddTransformOp()
    for frame, incidence in enumerate(incidences):
        ti = np.radians(incidence)
        wi = np.array([np.sin(ti), 0.0, np.cos(ti)])
        sun_op.Set(Gf.Matrix4d(*look_at((0, 0, 0), -wi).ravel().tolist()), frame)
        eye = 4.6 * np.array([-np.sin(ti), 0.0, np.cos(ti)])
        camera_op.Set(Gf.Matrix4d(*look_at(eye, (0, 0, 0)).ravel().tolist()), frame)
    stage.GetRootLayer().Save()
    return path


def _tile_pixels(shot: Path, resolution, frame: int, shape):
    """Per pixel of frame ``frame``: the tile (row, col) it sees, and whether it is at least
    one texel inside the tile (no bilinear blend with a neighbour) and wholly on the board
    (no silhouette pixel), from Mitsuba's uv and normal AOVs."""
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.mitsuba_scene import MitsubaScene
    from pipeline.render.usd_scene import read_scene

    description = read_scene(open_stage(shot), float(frame))
    aov = MitsubaScene(description, resolution, 16, integrator={
        "type": "aov", "aovs": "st:uv,n:sh_normal"}).render(float(frame))
    uv, covered = aov[..., :2], np.linalg.norm(aov[..., 2:5], axis=-1) > 0.999
    rows, cols = shape
    x = uv[..., 0] * cols
    y = (1.0 - uv[..., 1]) * rows  # texel rows top first
    tile_c, tile_r = np.floor(x / TILE).astype(int), np.floor(y / TILE).astype(int)
    fx, fy = x - tile_c * TILE, y - tile_r * TILE
    inside = (fx > 1.5) & (fx < TILE - 1.5) & (fy > 1.5) & (fy < TILE - 1.5)
    inside &= (uv > 0).all(-1) & (uv < 1).all(-1) & covered
    return tile_r, tile_c, inside


def _stats(image, reference, mask):
    ratio = image[mask] / reference[mask]
    rel = np.abs(ratio - 1)
    return {"mean_ratio": float(ratio.mean()), "mean": float(rel.mean()),
            "p95": float(np.percentile(rel, 95)), "pixels": int(mask.sum())}


def lobe_sweep(root: Path, sigmas, ks_values, incidences, resolution=(192, 128)) -> list[dict]:
    from pipeline.core.exr import read_exr_channels
    from pipeline.render.shot import render

    layer = _tiled_asset(root, sigmas, ks_values)
    shape = (len(ks_values) * TILE, len(sigmas) * TILE)
    aspect = shape[1] / shape[0]
    codes = [float(i) for i in range(len(incidences))]
    frames = {}
    for name, renderer, variant in (("mitsuba", "mitsuba", "library"),
                                    ("storm", "storm", "library"),
                                    ("storm_stdlib", "storm", "stdlib")):
        shot = _sweep_shot(root / f"sweep_{name}.usda", layer, aspect, incidences,
                           variant=variant)
        report = render(shot, root / name, codes, renderer=renderer, spp=64,
                        resolution=resolution)
        frames[name] = [read_exr_channels(root / name / f["file"], tuple("RGB"))
                        .astype(np.float64) for f in report["frames"]]
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.crosscheck import predicted
    from pipeline.render.usd_scene import read_scene

    rows = []
    stage = open_stage(root / "sweep_mitsuba.usda")
    for i, incidence in enumerate(incidences):
        tile_r, tile_c, inside = _tile_pixels(root / "sweep_mitsuba.usda", resolution, i,
                                              shape)
        reference = frames["mitsuba"][i]
        # The exact BRDF at each pixel's centre (the board is flat: the pixel's mean
        # surface point), to tell shading from pixel footprint.
        exact, mapped = predicted(read_scene(stage, float(i)), resolution, float(i))
        for r, ks in enumerate(ks_values):
            for c, sigma in enumerate(sigmas):
                mask = (inside & (tile_r == r) & (tile_c == c))[..., None] & (reference > 0)
                mask = np.broadcast_to(mask, reference.shape)
                if mask.sum() < 30:
                    continue
                rows.append({"sigma": sigma, "incidence_deg": incidence, "Ks": ks,
                             "storm": _stats(frames["storm"][i], reference, mask),
                             "storm_stdlib": _stats(frames["storm_stdlib"][i], reference,
                                                    mask),
                             "storm_vs_exact": _stats(frames["storm"][i], exact, mask),
                             "mitsuba_vs_exact": _stats(reference, exact, mask),
                             "ggx_mapping_vs_exact": _stats(mapped, exact, mask)})
    return rows


def _fitted_asset(root: Path, process: str, size: int, frames: int) -> Path:
    from pipeline.core.synthetic import synthesize
    from pipeline.fit.staf_fit import fit_staf
    from pipeline.publish.asset import publish

    sample = synthesize(process, (size, size), frames, noise=0.01, seed=1)
    model, _report = fit_staf(sample.tsv)
    model.write(root / f"{process}_model")
    return publish(root / f"{process}_model", process, root / "assets")


def textured(root: Path, processes, times, resolution=(192, 192)) -> dict:
    from pipeline.render.crosscheck import crosscheck

    out = {}
    for process in processes:
        layer = _fitted_asset(root, process, 48, 12)
        report = crosscheck(layer, root / f"cc_{process}", times, resolution=resolution, spp=64)
        out[process] = report
    return out


def run_times(root: Path, times, resolution=(512, 512)) -> tuple[dict, list]:
    """Seconds per frame of each choice on the lookdev scene (the drying asset), and the
    frames of each (PNG, display-referred) for the contact sheet."""
    from pipeline.render.shot import render

    layer = next((root / "assets" / "drying").glob("v*/drying.usda"))
    seconds, pngs = {}, {}
    choices = [("storm", "storm", "full", None), ("storm_stdlib", "storm", "full", "stdlib"),
               ("glsl", "glsl", "full", None), ("mitsuba", "mitsuba", "full", None)]
    for name, renderer, layout, variant in choices:
        source = layer
        if variant:
            source = _variant_copy(root, layer, variant)
        report = render(source, root / f"time_{name}", times, renderer=renderer, spp=64,
                        resolution=resolution, layout=layout)
        per_frame = [f["seconds"] for f in report["frames"]]
        seconds[name] = {"first_frame": per_frame[0],
                         "median_after_first": float(np.median(per_frame[1:])),
                         "renderer": report["renderer"]}
        pngs[name] = [root / f"time_{name}" / f["png"] for f in report["frames"]]
    return seconds, pngs


def _variant_copy(root: Path, layer: Path, variant: str) -> Path:
    """A copy of the asset's entry layer (beside its textures) that selects ``variant``."""
    from pxr import Usd

    stage = Usd.Stage.Open(str(layer))
    for prim in stage.Traverse():
        if prim.GetVariantSets().HasVariantSet("stafNetwork"):
            prim.GetVariantSet("stafNetwork").SetVariantSelection(variant)
    copy = layer.with_name(f"{layer.stem}_{variant}.usda")
    stage.GetRootLayer().Export(str(copy))
    return copy


def contact_sheet(pngs: dict, times, path: Path) -> None:
    from PIL import Image, ImageDraw

    columns = [("storm", "Storm"), ("mitsuba", "Mitsuba (64 spp)"), ("glsl", "MaterialX GLSL")]
    first = Image.open(pngs["storm"][0])
    w, h = first.size
    label = 16
    sheet = Image.new("RGB", (w * len(columns), (h + label) * len(times)), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    for row, t in enumerate(times):
        for col, (key, title) in enumerate(columns):
            sheet.paste(Image.open(pngs[key][row]).convert("RGB"), (col * w, row * (h + label)))
            draw.text((col * w + 4, row * (h + label) + h + 2), f"{title}, t = {t:g}",
                      fill=(220, 220, 220))
    sheet.save(path)


def _summary(rows, key):
    means = np.array([r[key]["mean"] for r in rows])
    p95s = np.array([r[key]["p95"] for r in rows])
    ratios = np.array([r[key]["mean_ratio"] for r in rows])
    return {"configurations": len(rows), "mean_of_means": float(means.mean()),
            "worst_mean": float(means.max()), "worst_p95": float(p95s.max()),
            "worst_mean_ratio_offset": float(np.abs(ratios - 1).max()),
            "over_goal": [(r["sigma"], r["incidence_deg"], r["Ks"]) for r in rows
                          if r[key]["mean"] > 0.02 or r[key]["p95"] > 0.05]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/bench-storm"))
    parser.add_argument("--quick", action="store_true",
                        help="3 sigmas x 2 Ks x 3 incidences, one textured sample, 256x256")
    args = parser.parse_args(argv)
    sigmas, ks_values, incidences = SIGMAS, KS, INCIDENCES
    processes, size = ("rusting", "drying"), (512, 512)
    if args.quick:
        sigmas, ks_values, incidences = (0.05, 0.2, 0.6), (1.0, 30.0), (0, 45, 75)
        processes, size = ("drying",), (256, 256)
    times = [0.0, 0.5, 1.0, 1.25]
    root = args.out
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    start = time.perf_counter()
    sweep = lobe_sweep(root, sigmas, ks_values, incidences)
    fitted = textured(root, processes, times)
    seconds, pngs = run_times(root, times, resolution=size)
    contact_sheet(pngs, times, root / "contact_sheet.png")
    result = {"lobe_sweep": sweep, "summary": {k: _summary(sweep, k) for k in (
                  "storm", "storm_stdlib", "storm_vs_exact", "mitsuba_vs_exact",
                  "ggx_mapping_vs_exact")},
              "textured": {p: r["times"] for p, r in fitted.items()},
              "seconds_per_frame": seconds, "resolution": list(size),
              "benchmark_seconds": round(time.perf_counter() - start, 1)}
    (root / "bench_storm.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = ["Uniform tiles (Kd 0.3): mean ratio, mean and p95 of the per-pixel |rel diff|",
             f"{'':>18}{'Storm / Mitsuba':<26}{'Storm stdlib / Mitsuba':<26}"
             f"{'Storm / exact':<17}{'Mitsuba / exact':<17}{'GGX map / exact':<16}",
             f"{'sigma':>6} {'inc':>4} {'Ks':>5}   {'library (exact lobe)':<26}"
             f"{'variant (GGX lobe)':<26}{'(pixel centre)':<17}{'(footprint)':<17}"
             f"{'(lobe alone)':<16}"]
    for r in sweep:
        a, b, c, d, e = (r[k] for k in ("storm", "storm_stdlib", "storm_vs_exact",
                                        "mitsuba_vs_exact", "ggx_mapping_vs_exact"))
        lines.append(f"{r['sigma']:>6g} {r['incidence_deg']:>4} {r['Ks']:>5g}   "
                     f"{a['mean_ratio']:.4f} {a['mean']:6.2%} {a['p95']:6.2%}     "
                     f"{b['mean_ratio']:.4f} {b['mean']:6.2%} {b['p95']:6.2%}     "
                     f"{c['mean']:6.2%} {c['p95']:6.2%}   {d['mean']:6.2%} {d['p95']:6.2%}   "
                     f"{e['mean']:6.2%} {e['p95']:6.2%}")
    for key, s in result["summary"].items():
        lines.append(f"{key}: {s['configurations']} configurations, mean of means "
                     f"{s['mean_of_means']:.2%}, worst mean {s['worst_mean']:.2%}, worst p95 "
                     f"{s['worst_p95']:.2%}; over the goal (2% / 5%): {s['over_goal'] or 'none'}")
    lines.append("")
    lines.append("textured fitted assets on the lookdev sphere, against Mitsuba")
    lines.append(f"{'sample':<8} {'t':>5}  {'Storm mean/p95':<18}{'GLSL mean/p95':<18}"
                 f"{'exact per pixel':<16}")
    for process, rows in result["textured"].items():
        for row in rows:
            lines.append(f"{process:<8} {row['time']:>5g}  {row['storm']['mean']:6.2%} "
                         f"{row['storm']['p95']:6.2%}    {row['glsl']['mean']:6.2%} "
                         f"{row['glsl']['p95']:6.2%}    {row['exact']['mean']:6.2%}")
    lines.append("")
    lines.append(f"seconds per frame, lookdev scene at {size[0]}x{size[1]} (first frame, then "
                 "median of the others)")
    for name, s in seconds.items():
        lines.append(f"{name:<13} {s['first_frame']:7.2f} {s['median_after_first']:7.2f}   "
                     f"{s['renderer']}")
    table = "\n".join(lines)
    (root / "table.txt").write_text(table + "\n")
    print(table)
    print(f"wrote {root / 'bench_storm.json'}, {root / 'table.txt'}, "
          f"{root / 'contact_sheet.png'} in {result['benchmark_seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
