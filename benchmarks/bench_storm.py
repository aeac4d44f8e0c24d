"""Benchmark: the look in every renderer, exact and portable, against Mitsuba (issues 15, 35).

Usage::

    .venv/bin/python benchmarks/bench_storm.py [--out DIR] [--smoke]

Mitsuba (the exact BSDF through the schema, path traced, 64 spp) is the reference
throughout. The paths:

- ``storm``: Storm with the project's files, the library network (the exact lobe);
- ``storm_portable``: Storm with none of the project's files on any path, the asset's
  default network (standard-library nodes only);
- ``glsl_portable``: MaterialX's GlslRenderer with the standard library only;
- ``cycles``: Blender's USD importer (default options), Cycles: the UsdPreviewSurface
  fallback;
- ``cycles_osl``: Cycles' OSL running MaterialX's GenOsl of the portable network.

Each is scored by the mean ratio to Mitsuba and the mean and 95th percentile of the
per-pixel relative difference, and the share of pixels more than 25% off, on:

1. **The lobe sweep.** A board tiled with uniform materials, sigma in {0.02 ... 0.6}
   x Ks in {0, 1, 10, 30} (Kd 0.3), under a normalized sun at incidence 0-75 degrees,
   seen in perspective from the mirror direction (one frame per incidence): 144
   configurations over each tile's interior. Beside the renders, from Mitsuba's AOVs,
   per pixel: the portable lobe (``ggx.portable_rho``) and **the floor**, the best
   single GGX lobe chosen for each tile's (sigma, Ks / Kd) alone (``ggx.floor_rho``).
   The goal for Storm portable: a mean within ``1.25 x floor + Storm library``'s own
   (what Storm adds to an exact lobe: pixel centres against Mitsuba's footprints).
2. **Textured fitted assets** (rusting and drying, fitted by ``staf fit staf``) at t =
   0, 0.5, 1, 1.25, on the lookdev sphere and on a shot written by hand (the asset
   referenced, its material bound to a board, a perspective camera, a sun).
3. **Run time** of Storm library and portable on the lookdev scene, first frame and
   the median of the others, with its ratio to Storm library's; beside them, as a
   diagnostic, the portable network with its maps read unfiltered (what llvmpipe's
   software anisotropic filtering costs); and a contact sheet Mitsuba | Storm library | Storm
   portable | Cycles of the lookdev scene at the four times.
4. **Bytes**: the UsdPreviewSurface fallback's and the portable network's, against the
   asset's.

Writes ``bench_storm.json``, ``table.txt`` and ``contact_sheet.png`` to ``--out`` (default
``build/bench-storm``). ``--smoke``: one configuration of each part, small, fast.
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
TIMES = (0.0, 0.5, 1.0, 1.25)
TILE = 8  # texels per tile side
KD = 0.3
#: The paths scored, each ``staf render``'s renderer and its portable flag.
PATHS = {"storm": ("storm", False), "storm_portable": ("storm", True),
         "glsl_portable": ("glsl", True), "cycles": ("cycles", False),
         "cycles_osl": ("cycles-osl", False)}
PREVIEW_TIME = 0.5  # pipeline.publish.preview.PREVIEW_TIME: what Blender's import shows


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


def _sweep_shot(path: Path, layer: Path, aspect: float, incidences) -> Path:
    """The board under a sun at each incidence (frame i), seen from the mirror direction;
    the asset's network as referenced (its default)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux, UsdShade

    from pipeline.render.lookdev import board, define_mesh, look_at

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(len(incidences) - 1)
    asset = stage.DefinePrim("/World/Tiles")
    asset.GetReferences().AddReference(str(layer))
    material = UsdShade.Material(stage.GetPrimAtPath("/World/Tiles/mtl/STAF"))
    define_mesh(stage, "/World/Board", board(1.0 / aspect), material)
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


def _stats(image, reference, mask) -> dict:
    """:func:`pipeline.render.crosscheck.compare`, with the pixels compared."""
    from pipeline.render.crosscheck import compare

    return {**compare(image, reference, mask), "pixels": int(mask.sum())}


def _static_at(shot: Path, code: float) -> Path:
    """A copy of ``shot`` with every time-sampled transform held at ``code`` (MaterialX's
    GLSL renderer draws static scenes only)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(shot))
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Xformable):
            for op in UsdGeom.Xformable(prim).GetOrderedXformOps():
                if op.GetNumTimeSamples():
                    value = op.Get(code)
                    op.GetAttr().Clear()
                    op.Set(value)
    path = shot.with_name(f"{shot.stem}_at{code:g}.usda")
    stage.GetRootLayer().Export(str(path))
    return path


def _render_all(shot: Path, out: Path, codes, resolution, spp, paths) -> dict:
    """Each path's frames (and Mitsuba's), ``{name: [(H, W, 3), ...]}``, and the reports.
    A moving shot is drawn frame by frame, held still, where the renderer needs it (GLSL)."""
    from pipeline.core.exr import read_exr_channels
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.shot import render
    from pipeline.render.usd_scene import read_scene

    moving = read_scene(open_stage(shot), codes[0]).animated
    frames, reports = {}, {}
    for name, (renderer, portable) in [("mitsuba", ("mitsuba", False)),
                                       *((p, PATHS[p]) for p in paths)]:
        runs = [(shot, codes, out / name)] if not (moving and renderer == "glsl") else [
            (_static_at(shot, code), [code], out / f"{name}_{i}")
            for i, code in enumerate(codes)]
        frames[name] = []
        for source, run_codes, folder in runs:
            report = render(source, folder, run_codes, renderer=renderer, portable=portable,
                            spp=spp, resolution=resolution, overwrite=True)
            frames[name] += [read_exr_channels(folder / f["file"], tuple("RGB"))
                             .astype(np.float64) for f in report["frames"]]
        reports[name] = report
    return frames, reports


def lobe_sweep(root: Path, sigmas, ks_values, incidences, paths,
               resolution=(192, 128)) -> list[dict]:
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.crosscheck import per_pixel
    from pipeline.render.usd_scene import read_scene

    layer = _tiled_asset(root, sigmas, ks_values)
    shape = (len(ks_values) * TILE, len(sigmas) * TILE)
    shot = _sweep_shot(root / "sweep.usda", layer, shape[1] / shape[0], incidences)
    codes = [float(i) for i in range(len(incidences))]
    frames, _ = _render_all(shot, root / "sweep", codes, resolution, 64, paths)
    stage, lobes, rows = open_stage(shot), {}, []
    for i, incidence in enumerate(incidences):
        images = per_pixel(read_scene(stage, float(i)), resolution, float(i),
                           floor_lobes=lobes)
        st, covered = images.pop("st"), images.pop("covered")
        x, y = st[..., 0] * shape[1], (1.0 - st[..., 1]) * shape[0]
        tile_c, tile_r = np.floor(x / TILE).astype(int), np.floor(y / TILE).astype(int)
        fx, fy = x - tile_c * TILE, y - tile_r * TILE
        # At least two texels inside the tile: no renderer's filter reaches a neighbour.
        inside = (fx > 2) & (fx < TILE - 2) & (fy > 2) & (fy < TILE - 2) & covered
        reference = frames["mitsuba"][i]
        for r, ks in enumerate(ks_values):
            for c, sigma in enumerate(sigmas):
                mask = inside & (tile_r == r) & (tile_c == c)
                if mask.sum() < 20:
                    continue
                row = {"sigma": sigma, "incidence_deg": incidence, "Ks": ks}
                for name in paths:
                    row[name] = _stats(frames[name][i], reference, mask)
                for name, image in images.items():
                    row[name] = _stats(image, reference, mask)
                row["portable_lobe_vs_floor"] = row["portable_lobe"]["mean"] / max(
                    row["floor"]["mean"], 1e-12)
                if "storm_portable" in row and "storm" in row:
                    allowed = 1.25 * row["floor"]["mean"] + row["storm"]["mean"]
                    row["storm_portable_within_goal"] = row["storm_portable"]["mean"] <= allowed
                rows.append(row)
    return rows


def _fitted_asset(root: Path, process: str, size: int, frames: int) -> Path:
    from pipeline.core.synthetic import synthesize
    from pipeline.fit.staf_fit import fit_staf
    from pipeline.publish.asset import publish

    sample = synthesize(process, (size, size), frames, noise=0.01, seed=1)
    model, _report = fit_staf(sample.tsv)
    model.write(root / f"{process}_model")
    return publish(root / f"{process}_model", process, root / "assets")


def _hand_written_shot(path: Path, layer: Path, times) -> Path:
    """The asset referenced, its material bound to a board the camera fills, a perspective
    camera, a sun at 0.53 degrees normalized; t = the time codes given."""
    samples = ", ".join(f"{i}: {t}" for i, t in enumerate(times))
    path.write_text(f"""#usda 1.0
(
    defaultPrim = "World"
    startTimeCode = 0
    endTimeCode = {len(times) - 1}
    metersPerUnit = 1
    upAxis = "Y"
)

def Xform "World"
{{
    def "Asset" (
        prepend references = @{layer}@
    )
    {{
        over "mtl"
        {{
            over "STAF"
            {{
                float inputs:staf:time.timeSamples = {{ {samples} }}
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
        float inputs:intensity = 2.5
        bool inputs:normalize = true
        float3 xformOp:rotateXYZ = (-30, 20, 0)
        uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
    }}

    def Camera "Camera"
    {{
        float focalLength = 50
        float horizontalAperture = 24
        float verticalAperture = 24
        double3 xformOp:translate = (0, 0, 3.9)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
}}
""")
    return path


def textured(root: Path, processes, times, paths, size, resolution) -> dict:
    """Per sample, per place (the lookdev sphere, the hand-written shot), per time: each
    path's scores against Mitsuba, and the portable lobe's and the exact BRDF's per pixel."""
    from pipeline.core.usd_stage import open_stage
    from pipeline.render.crosscheck import (
        _interior,
        _read_rgba,
        compare,
        crosscheck,
        predicted,
    )
    from pipeline.render.shot import rendered_frames
    from pipeline.render.usd_scene import read_scene

    out = {}
    for process in processes:
        layer = _fitted_asset(root, process, size, 12)
        report = crosscheck(layer, root / f"cc_{process}", times, resolution=resolution,
                            spp=64, renderers=("mitsuba", *paths), overwrite=True)
        rows = {"sphere": report["times"]}
        shot = _hand_written_shot(root / f"shot_{process}.usda", layer, times)
        frames, _ = _render_all(shot, root / f"shot_{process}", list(range(len(times))),
                                resolution, 64, paths)
        stage, shot_rows = open_stage(shot), []
        for i, t in enumerate(times):
            reference = frames["mitsuba"][i]
            files = rendered_frames(root / f"shot_{process}" / "mitsuba")
            coverage = _read_rgba(files[i])[..., 3]
            mask = _interior(coverage)
            exact, lobe = predicted(read_scene(stage, float(i)), resolution, float(i))
            row = {"time": t, "pixels": int(mask.sum()),
                   "exact": compare(exact, reference, mask),
                   "portable_lobe": compare(lobe, reference, mask)}
            for name in paths:
                row[name] = compare(frames[name][i], reference, mask)
            shot_rows.append(row)
        rows["shot"] = shot_rows
        out[process] = {"layer": str(layer), "rows": rows,
                        "seconds_per_frame": report["renderers"]}
    return out


def _nearest_filtered_copy(layer: Path, root: Path) -> Path:
    """A copy of ``layer``'s version whose portable network reads its maps unfiltered.

    A diagnostic, not a way to render: Storm's GL backend (``hgiGL/sampler.cpp``) asks
    for 16x anisotropic filtering on every sampler whose filter is not nearest, and
    llvmpipe filters in software. The copy's frame time tells that cost from the
    network's own (the library network reads its texels with ``texelFetch``)."""
    from pxr import Sdf

    from pipeline.core.manifest import MANIFEST, sha256

    version = root / "nearest_filtered" / layer.parent.name
    shutil.copytree(layer.parent, version)
    for path in version.rglob("*"):  # published files are sealed read-only
        path.chmod(0o755 if path.is_dir() else 0o644)
    edited = 0
    for path in version.glob("*.usd*"):
        sdf = Sdf.Layer.FindOrOpen(str(path))

        def nearest(spec_path, sdf=sdf):
            nonlocal edited
            spec = sdf.GetPrimAtPath(spec_path) if spec_path.IsPrimPath() else None
            shader_id = spec.attributes.get("info:id") if spec else None
            image = shader_id is not None and str(shader_id.default).startswith("ND_image")
            if image and "inputs:filtertype" in spec.attributes:
                spec.attributes["inputs:filtertype"].default = "closest"
                edited += 1

        sdf.Traverse(Sdf.Path.absoluteRootPath, nearest)
        sdf.Save()
    if not edited:
        raise RuntimeError(f"{layer}: no image node of the portable network was found")
    # A version of its own: its manifest says what its edited layers now hold (every
    # reader checks a version against its manifest before it uses it).
    manifest = json.loads((version / MANIFEST).read_text())
    manifest["files"] = {rel: sha256(version / rel) for rel in manifest["files"]}
    (version / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return version / layer.name


def run_times(root: Path, layer: Path, times, resolution) -> tuple[dict, dict]:
    """Seconds per frame on the full lookdev scene, and each choice's PNG frames.

    ``storm_portable_nearest`` is the diagnostic of :func:`_nearest_filtered_copy`."""
    from pipeline.render.shot import render

    seconds, pngs = {}, {}
    nearest = _nearest_filtered_copy(layer, root)
    for name, renderer, portable, source in (
            ("mitsuba", "mitsuba", False, layer), ("storm", "storm", False, layer),
            ("storm_portable", "storm", True, layer),
            ("storm_portable_nearest", "storm", True, nearest),
            ("cycles", "cycles", False, layer)):
        report = render(source, root / f"time_{name}", times, renderer=renderer,
                        portable=portable, spp=64, resolution=resolution, overwrite=True)
        per_frame = [f["seconds"] for f in report["frames"]]
        seconds[name] = {"first_frame": per_frame[0],
                         "median_after_first": float(np.median(per_frame[1:] or per_frame)),
                         "renderer": report["renderer"], "network": report["network"]}
        pngs[name] = [root / f"time_{name}" / f["png"] for f in report["frames"]]
    library = seconds["storm"]["median_after_first"]
    for s in seconds.values():
        s["to_storm_library"] = s["median_after_first"] / library
    return seconds, pngs


def contact_sheet(pngs: dict, times, path: Path) -> None:
    from PIL import Image, ImageDraw

    columns = [("mitsuba", "Mitsuba (exact, 64 spp)"), ("storm", "Storm, library"),
               ("storm_portable", "Storm, portable, no project files"),
               ("cycles", "Cycles, Blender's import")]
    first = Image.open(pngs["mitsuba"][0])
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


def asset_bytes(layer: Path) -> dict:
    """The version's bytes; its UsdPreviewSurface fallback's (the baked maps); its portable
    network's (the variant's specs alone, as crate)."""
    import tempfile

    from pxr import Sdf

    version = layer.parent
    report = json.loads((version / "report.json").read_text())
    name = report["asset"]
    mtl = Sdf.Layer.FindOrOpen(str(version / f"{name}_mtl.usdc"))
    sizes = {}
    with tempfile.TemporaryDirectory() as tmp:
        for variant in ("portable", "library"):
            alone = Sdf.Layer.CreateAnonymous(".usdc")
            source = f"/{name}/mtl/STAF{{stafNetwork={variant}}}"
            Sdf.CreatePrimInLayer(alone, "/STAF")
            Sdf.CopySpec(mtl, source, alone, "/STAF")
            path = Path(tmp) / f"{variant}.usdc"
            alone.Export(str(path))
            sizes[variant] = path.stat().st_size
    total = report["bytes"]
    return {"asset": total, "preview": report["preview"]["bytes"],
            "preview_share": report["preview"]["bytes"] / total,
            "portable_network": sizes["portable"], "portable_share": sizes["portable"] / total,
            "library_network": sizes["library"],
            "portable_nodes": report["portable_network"]["nodes"],
            "curves": report["portable_network"]["curves"]}


def _summary(rows, key) -> dict:
    stats = [r[key] for r in rows if key in r]
    return {"configurations": len(stats),
            "mean_ratio": float(np.mean([s["mean_ratio"] for s in stats])),
            "mean": float(np.mean([s["mean"] for s in stats])),
            "p95": float(np.max([s["p95"] for s in stats])),
            "over_25": float(np.mean([s["over_25"] for s in stats])),
            "worst_mean": float(np.max([s["mean"] for s in stats]))}


def _line(label, s) -> str:
    return (f"{label:<36} {s['mean_ratio']:>10.4f} {s['mean']:>8.2%} {s['p95']:>8.2%} "
            f"{s['over_25']:>9.2%}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/bench-storm"))
    parser.add_argument("--smoke", action="store_true",
                        help="one configuration of each part at small sizes (minutes)")
    args = parser.parse_args(argv)
    sigmas, ks_values, incidences, times = SIGMAS, KS, INCIDENCES, TIMES
    processes, size, sphere, lookdev = ("rusting", "drying"), 48, (192, 192), (512, 512)
    paths = tuple(PATHS)
    if args.smoke:
        sigmas, ks_values, incidences, times = (0.2,), (1.0,), (30,), (0.0, 1.0)
        processes, size, sphere, lookdev = ("drying",), 16, (64, 64), (96, 96)
    root = args.out
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    start = time.perf_counter()
    sweep = lobe_sweep(root, sigmas, ks_values, incidences, paths)
    fitted = textured(root, processes, times, paths, size, sphere)
    layer = Path(fitted[processes[-1]]["layer"])
    seconds, pngs = run_times(root, layer, times, lookdev)
    contact_sheet(pngs, times, root / "contact_sheet.png")
    imported = json.loads((root / "time_cycles" / "render.json").read_text()).get("imported")
    goal = [r for r in sweep if "storm_portable_within_goal" in r]
    result = {
        "lobe_sweep": sweep,
        "summary": {k: _summary(sweep, k) for k in (*paths, "portable_lobe", "floor", "exact")},
        "sweep_goal": {"configurations": len(goal),
                       "within": sum(r["storm_portable_within_goal"] for r in goal),
                       "outside": [(r["sigma"], r["incidence_deg"], r["Ks"]) for r in goal
                                   if not r["storm_portable_within_goal"]]},
        "textured": fitted, "seconds_per_frame": seconds, "lookdev_resolution": list(lookdev),
        "bytes": {p: asset_bytes(Path(fitted[p]["layer"])) for p in processes},
        "blender_import": imported,
        "benchmark_seconds": round(time.perf_counter() - start, 1)}
    (root / "bench_storm.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = ["Against Mitsuba (the exact model): mean ratio, mean and p95 of the per-pixel",
             "relative difference, share of pixels more than 25% off",
             "", f"lobe sweep ({len(sweep)} configurations; p95: the worst configuration's)",
             f"{'':<36} {'ratio':>10} {'mean':>8} {'p95':>8} {'>25% off':>9}"]
    names = {"storm": "Storm, library", "storm_portable": "Storm portable, no project files",
             "glsl_portable": "MaterialX GLSL, stdlib only", "cycles": "Cycles, Blender import",
             "cycles_osl": "Cycles OSL, portable", "portable_lobe": "portable lobe per pixel",
             "floor": "floor (best single GGX) per pixel", "exact": "exact BRDF per pixel"}
    for key, label in names.items():
        lines.append(_line(label, result["summary"][key]))
    g = result["sweep_goal"]
    lines.append(f"Storm portable within 1.25 x floor + Storm library's own: {g['within']} of "
                 f"{g['configurations']}; outside: {g['outside'] or 'none'}")
    for process, data in fitted.items():
        for place, rows in data["rows"].items():
            where = "the lookdev sphere" if place == "sphere" else "a hand-written shot"
            lines += ["", f"{process} on {where} (Cycles' import shows the preview time, "
                      f"t = {PREVIEW_TIME:g}, at every frame)"]
            for row in rows:
                for key, label in names.items():
                    if key in row:
                        lines.append(_line(f"t {row['time']:<5g} {label}", row[key]))
    lines += ["", f"seconds per frame, lookdev scene {lookdev[0]}x{lookdev[1]} (first, then "
              "median of the others, and its ratio to Storm library's)"]
    for name, s in seconds.items():
        lines.append(f"{name:<22} {s['first_frame']:7.2f} {s['median_after_first']:7.2f} "
                     f"{s['to_storm_library']:6.2f}x   {s['renderer']} ({s['network']})")
    lines.append("storm_portable_nearest: the portable network with its maps read unfiltered, "
                 "a diagnostic (Storm asks for 16x anisotropic filtering, llvmpipe does it "
                 "in software)")
    lines += ["", "bytes"]
    for process, b in result["bytes"].items():
        lines.append(f"{process}: asset {b['asset']}, UsdPreviewSurface fallback {b['preview']} "
                     f"({b['preview_share']:.1%}), portable network {b['portable_network']} "
                     f"({b['portable_share']:.1%}, {b['portable_nodes']} nodes), library "
                     f"network {b['library_network']}")
    if imported:
        lines += ["", "Blender's import (default options), per material: node types"]
        lines += [f"{m}: {', '.join(v['nodes'])}; Principled inputs linked: "
                  f"{', '.join(v['principled_linked'])}"
                  for m, v in imported["materials"].items()]
    table = "\n".join(lines)
    (root / "table.txt").write_text(table + "\n")
    print(table)
    print(f"wrote {root / 'bench_storm.json'}, {root / 'table.txt'}, "
          f"{root / 'contact_sheet.png'} in {result['benchmark_seconds']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
