"""The ``staf`` command line. It parses arguments and calls stage APIs; no logic lives here.

Exit status: 0 on success, 1 with a one-line reason on stderr for a user
error (bad input, impossible fit), 2 for bad usage, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import sys
from pathlib import Path

from .core.errors import FitError, InputError, StafError


def _progress_bar(desc: str, total: int):
    """A tqdm bar on stderr, silent when stderr is not a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="px", unit_scale=True, leave=False,
                disable=None, file=sys.stderr)


def _fit_progress():
    bars = {}

    def update(name: str, done: int, total: int) -> None:
        bar = bars.get(name)
        if bar is None:
            bar = bars[name] = _progress_bar(f"fit {name}", total)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return update


def _fit_options(args):
    from .fit import FitOptions

    extra = {}
    if getattr(args, "parameters", None):
        extra["parameters"] = tuple(p.strip() for p in args.parameters.split(",") if p.strip())
    return FitOptions(
        subset_size=args.subset, iterations=args.iterations,
        solver_iterations=args.solver_iterations, grid=args.grid, seed=args.seed,
        tile_pixels=args.tile_pixels, coherence=args.coherence, **extra,
    )


def _print_json(data) -> None:
    print(json.dumps(data, indent=2, default=str))


def _parts_dir(out: Path) -> Path:
    """Where a fit keeps its finished parts (``docs/formats.md``): beside its output."""
    return out.parent / f".{out.name}.parts"


@contextlib.contextmanager
def _parts_kept_for_rerun(parts: Path, *, after_crash: bool):
    """Remove ``parts`` when the fit fails on bad input (nothing to resume), or on any
    failure unless ``after_crash`` (a cluster run, whose finished parts a rerun picks
    up). The caller removes them once the output is written."""
    try:
        yield
    except BaseException as exc:
        if not after_crash or isinstance(exc, InputError | FitError):
            shutil.rmtree(parts, ignore_errors=True)
        raise


# ---------------------------------------------------------------- commands
def cmd_fit_staf(args) -> int:
    from .core.folders import check_output_dir, write_text_atomic
    from .core.tsv import TsvBrdf
    from .fit import fit_staf
    from .fit.report import format_fit_table

    check_output_dir(args.out, overwrite=args.overwrite)

    distributed = bool(args.workers or args.scheduler)
    if args.curves != "1" and distributed:
        raise InputError("--workers/--scheduler run the one-curve fit only, for now "
                         "(drop them or use --curves 1)")
    parts = None
    if args.curves == "1":
        from .core.cluster import dask_client

        # The one-curve fit reads the folder band by band (here or on the workers):
        # no process holds the whole stack.
        tsv = TsvBrdf.read_header(args.tsv_dir)
        parts = _parts_dir(args.out)
        with _parts_kept_for_rerun(parts, after_crash=distributed), \
                dask_client(args.scheduler, args.workers) as client:
            model, report = fit_staf(tsv, _fit_options(args), progress=_fit_progress(),
                                     client=client, parts_dir=parts)
        data = report.to_json()
    else:
        from .fit.multi import curves_json, fit_staf_curves

        tsv = TsvBrdf.read(args.tsv_dir)
        try:
            curves = args.curves if args.curves == "auto" else int(args.curves)
        except ValueError:
            raise InputError(f"--curves {args.curves!r}: expected auto or a number") from None
        model, multi = fit_staf_curves(tsv, curves, _fit_options(args),
                                       progress=_fit_progress())
        report = multi["fit"]
        full = curves_json(multi)
        data = {**full.pop("fit"), "curves": full}
    text = json.dumps(data, indent=2) + "\n"
    model.write(args.out, overwrite=args.overwrite, extra_files={"fit_report.json": text})
    if parts is not None:
        shutil.rmtree(parts, ignore_errors=True)  # the model is written: no rerun needs them
    if args.report:
        write_text_atomic(args.report, text)
    if args.json:
        _print_json({"model": str(args.out), **data})
    else:
        print(format_fit_table(report))
        if "curves" in data:
            print(f"curve sets: {data['curves']['curves']} ({data['curves']['reason']})")
        print(f"model written to {args.out}")
    return 0


def cmd_fit_brdf(args) -> int:
    from .fit.brdf_fit import BrdfOptions, fit_brdf, write_brdf

    bar = {}

    def progress(done, total):
        if "bar" not in bar:
            from tqdm import tqdm

            bar["bar"] = tqdm(total=total, desc="fit brdf", unit="frame", leave=False,
                              disable=None, file=sys.stderr)
        bar["bar"].update(done - bar["bar"].n)

    from .core.cluster import dask_client
    from .core.folders import check_output_dir

    check_output_dir(args.out, overwrite=args.overwrite)
    options = BrdfOptions(texels=args.texels, sample_size_m=args.sample_size,
                          mirror_exclusion_deg=args.mirror_exclusion)
    # Per-frame results of a cluster run, kept until the folder is written: a rerun
    # after a crash picks them up.
    parts = _parts_dir(args.out)
    with _parts_kept_for_rerun(parts, after_crash=True), \
            dask_client(args.scheduler, args.workers) as client:
        tsv, report = fit_brdf(args.capture_dir, options, progress=progress, client=client,
                               parts_dir=parts)
    if "bar" in bar:
        bar["bar"].close()
    write_brdf(tsv, report, args.out, overwrite=args.overwrite)
    shutil.rmtree(parts, ignore_errors=True)
    summary = {"out": str(args.out), "frames": tsv.n_frames, "texels": report["texels"],
               "wall_s": report["wall_s"],
               "kd_valid": float(tsv.valid[..., 0].mean()),
               "specular_determined": float(tsv.valid[..., 3].mean())}
    if args.json:
        _print_json(summary)
    else:
        print(f"fitted {summary['frames']} frames at {summary['texels']}x{summary['texels']} "
              f"texels in {summary['wall_s']:.1f} s: Kd valid {summary['kd_valid']:.1%}, "
              f"Ks/sigma determined {summary['specular_determined']:.1%} -> {args.out}")
    return 0


def cmd_eval(args) -> int:
    from .core.exr import write_exr
    from .core.params import PARAMETER_NAMES, clamp_parameters
    from .core.staf import StafModel

    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise StafError(f"{out}: exists (pass --overwrite)")
    source = Path(args.model_dir)
    if source.suffix in (".usda", ".usd", ".usdc") or (source / "manifest.json").is_file():
        from .core.shading.usd_material import read_asset

        model = read_asset(source)  # a published asset: its layer and textures alone
    else:
        model = StafModel.read(source)
    values, counts = clamp_parameters(model.evaluate(args.time, clamp=False))
    clamped = dict(zip(PARAMETER_NAMES, map(int, counts), strict=True))
    write_exr(out, {p: values[..., k] for k, p in enumerate(PARAMETER_NAMES)},
              attributes={"staf:globalTime": f"{args.time:.9g}",
                          "staf:clamped": json.dumps(clamped)})
    if args.json:
        _print_json({"out": str(out), "time": args.time, "height": model.shape[0],
                     "width": model.shape[1], "channels": list(PARAMETER_NAMES),
                     "clamped": clamped})
    else:
        print(out)
        if any(clamped.values()):
            texels = model.shape[0] * model.shape[1]
            print("staf: note: clamped to the physical range (Kd, Ks >= 0, sigma >= 1e-4): " +
                  ", ".join(f"{p} {n} of {texels} texels" for p, n in clamped.items() if n),
                  file=sys.stderr)
    return 0


def cmd_import_cave(args) -> int:
    from .core.cave import read_cave_sample

    sample = read_cave_sample(args.src)
    sample.tsv.write(args.out, overwrite=args.overwrite)
    result = {"sample": sample.name, "tsv": str(args.out), "frames": sample.tsv.n_frames,
              "height": sample.tsv.shape[0], "width": sample.tsv.shape[1]}
    if args.model_out:
        if sample.model is None:
            raise StafError(f"{args.src}: no SIM/ folder, so there is no STAF model to import")
        sample.model.write(args.model_out, overwrite=args.overwrite)
        result["model"] = str(args.model_out)
    if args.json:
        _print_json(result)
    else:
        print(f"imported {sample.name}: {sample.tsv.n_frames} frames "
              f"{sample.tsv.shape[1]}x{sample.tsv.shape[0]} -> {args.out}"
              + (f", model -> {args.model_out}" if args.model_out else ""))
    return 0


def cmd_synth(args) -> int:
    from .core.synthetic import write_synthetic_tsv

    # Frame by frame: a 2048x2048 sample's stack need not fit in memory.
    truth = write_synthetic_tsv(args.out, args.process, (args.size, args.size), args.frames,
                                noise=args.noise, seed=args.seed, overwrite=args.overwrite)
    if args.truth_out:
        truth.write(args.truth_out, overwrite=args.overwrite)
    print(args.out)
    return 0


def cmd_bench_fit(args) -> int:
    from .fit.bench import run_fit_sweep

    result = run_fit_sweep(Path(args.out), size=args.size, frames=args.frames,
                           process=args.process, quick=args.quick)
    if args.json:
        _print_json(result)
    else:
        print((Path(args.out) / "fit_sweep.md").read_text())
        print(f"wrote {args.out}/fit_sweep.json, fit_sweep.md, fit_sweep.png")
    return 0


def cmd_capture(args) -> int:
    from .capture.run import run_capture
    from .capture.sim_controller import FaultPlan

    faults = None
    if args.sim_fault_rate or args.sim_failed_lamp or args.sim_failed_camera:
        rate = args.sim_fault_rate
        faults = FaultPlan(seed=args.seed, drop_rx=rate, corrupt_rx=rate, drop_tx=rate,
                           corrupt_tx=rate, failed_lamps=frozenset(args.sim_failed_lamp),
                           failed_cameras=frozenset(args.sim_failed_camera))
    leds = [int(v) for v in args.leds.split(",")] if args.leds else None
    width, _, height = args.resolution.partition("x")
    try:
        resolution = (int(width), int(height))
    except ValueError:
        raise InputError(f"--resolution: expected WIDTHxHEIGHT, got {args.resolution!r}") \
            from None
    from .core.cluster import dask_client

    with dask_client(args.scheduler, args.workers) as client:
        manifest = run_capture(
            args.out, frames=args.frames, interval_s=args.interval, sim=args.sim,
            port=args.port, camera_adapter=args.camera_adapter, dome_file=args.dome,
            resume=args.resume, realtime=args.realtime, seed=args.seed, resolution=resolution,
            fov_deg=args.fov, texels=args.texels, leds=leds,
            min_elevation_deg=args.min_elevation, white_shots=args.white_shots,
            calibration=not args.no_calibration, faults=faults,
            progress=sys.stderr.isatty(), client=client)
    units = manifest["units"]
    summary = {"out": str(args.out), "units": len(units),
               "images": sum(u["images"] for u in units),
               "faults": sorted({f for u in units for f in u["faults"]})}
    if args.json:
        _print_json(summary)
    else:
        print(f"captured {summary['units']} units ({summary['images']} images) into {args.out}")
        for fault in summary["faults"]:
            print(f"  fault: {fault}")
    return 0


def cmd_calibrate(args) -> int:
    from .capture.calibration import calibrate_capture

    calibration = calibrate_capture(args.capture_dir)
    report = calibration.report
    if args.json:
        _print_json(report)
    else:
        cams = report["cameras"]
        if isinstance(cams, dict):
            print(f"cameras: RMS reprojection {cams['rms_reprojection_px']:.3f} px over "
                  f"{sum(cams['observations'])} wand observations, {cams['outliers']} outliers")
        else:
            print(f"cameras: {cams}")
        leds = report["leds"]
        if isinstance(leds, dict):
            print(f"LEDs: {leds['located']} of {leds['of']} located, worst ray RMS "
                  f"{leds['max_ray_rms_mm']:.3f} mm")
        else:
            print(f"LEDs: {leds}")
        print(f"wrote {Path(args.capture_dir) / 'calibration.json'}")
    return 0


def _render_times(args) -> list[float]:
    from .render.shot import parse_frames

    if args.frames is not None:
        return parse_frames(args.frames)
    if args.time is not None:
        return [args.time]
    return [0.0, 0.5, 1.0]


def _frame_progress(total: int):
    from tqdm import tqdm

    bar = tqdm(total=total, desc="render", unit="frame", leave=False, disable=None,
               file=sys.stderr)

    def update(done: int, _total: int) -> None:
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    return update


def cmd_render(args) -> int:
    from .render.shot import parse_resolution, render

    times = _render_times(args)
    resolution = parse_resolution(args.res)
    if (args.path / "model.json").is_file():
        return _render_model_folder(args, times)
    args.renderer = args.renderer or "mitsuba"
    if args.compare:
        from .render.crosscheck import crosscheck

        report = crosscheck(args.path, args.out, times, resolution=resolution or (256, 256),
                            spp=args.spp)
        if args.json:
            _print_json(report)
        else:
            print(f"against {report['reference']}, per-pixel relative difference on the lit "
                  "sphere")
            print(f"{'time':<6} {'renderer':<22} {'mean ratio':>10} {'mean':>8} {'p95':>8}")
            names = {"glsl": "MaterialX GLSL", "storm": "Storm", "exact": "exact BRDF per pixel",
                     "ggx_fallback": "GGX fallback per pixel"}
            for row in report["times"]:
                for key, label in names.items():
                    if key in row:
                        r = row[key]
                        print(f"{row['time']:<6g} {label:<22} {r['mean_ratio']:>10.4f} "
                              f"{r['mean']:>8.2%} {r['p95']:>8.2%}")
            print(f"wrote {args.out / 'crosscheck.json'}")
        return 0
    report = render(args.path, args.out, times, renderer=args.renderer, spp=args.spp,
                    resolution=resolution, camera=args.camera, display=args.display,
                    view=args.view, progress=_frame_progress(len(times)))
    for warning in report["warnings"]:
        print(f"staf: warning: {warning}", file=sys.stderr)
    if args.json:
        _print_json(report)
    else:
        seconds = [f["seconds"] for f in report["frames"]]
        print(f"rendered {len(seconds)} frames ({report['renderer']}, "
              f"{report['resolution'][0]}x{report['resolution'][1]}, {report['spp']} spp) "
              f"into {args.out}: {sum(seconds):.1f} s, {seconds[-1]:.2f} s for the last frame")
    return 0


def _render_model_folder(args, times) -> int:
    """An unpublished model folder: the MaterialX validation renders (issue 5)."""
    from .core.staf import StafModel
    from .render.glsl import render_model

    if args.renderer not in (None, "glsl"):
        raise InputError(f"{args.path}: a model folder renders with --renderer glsl only "
                         "(publish it for Mitsuba: staf publish)")
    model = StafModel.read(args.path)
    if args.out.exists() and any(args.out.iterdir()) and not args.overwrite:
        raise InputError(f"{args.out}: exists and is not empty (pass --overwrite)")
    files = render_model(model, args.out, times, lit_size=args.size,
                         incidence_deg=args.incidence)
    if args.json:
        _print_json({"out": str(args.out), "files": [str(f) for f in files]})
    else:
        print(f"rendered {len(times)} times with MaterialX GLSL into {args.out}")
    return 0


def cmd_edit(args) -> int:
    from .core.color import read_image
    from .edit import edits
    from .edit.quilting import synthesize

    model = edits.load_model(args.source)
    parameters = ([p.strip() for p in args.parameters.split(",") if p.strip()]
                  if getattr(args, "parameters", None) else None)
    report: dict = {}
    if args.edit == "normalize":
        edited = edits.normalize(model, parameters)
    elif args.edit == "extrapolate":
        t0, _, t1 = args.range.partition(":")
        try:
            t0, t1 = float(t0), float(t1)
        except ValueError:
            raise InputError(f"--range {args.range!r}: expected T0:T1") from None
        edited, report = edits.extrapolate(model, t0, t1)
        maps = {k: report.pop(k) for k in ("enters", "leaves")}
        if args.clamp_map:
            from .core.exr import write_exr
            from .core.params import PARAMETER_NAMES

            write_exr(args.clamp_map, {f"{m}.{p}": maps[m][..., k] for m in maps
                                       for k, p in enumerate(PARAMETER_NAMES)})
    elif args.edit == "control":
        sources = [s for s in ("mask", "rate_image", "heat_source", "mesh")
                   if getattr(args, s) is not None]
        if len(sources) != 1:
            raise InputError("control: give exactly one of --mask, --rate-image, "
                             "--heat-source, --mesh")
        if args.mask is not None:
            field = edits.rates_from_mask(read_image(args.mask, linearize=False)[..., 0] > 0.5,
                                          scale=args.scale)
        elif args.rate_image is not None:
            field = read_image(args.rate_image, linearize=False)[..., 0]
        elif args.heat_source is not None:
            try:
                u, v, radius = (float(x) for x in args.heat_source.split(","))
            except ValueError:
                raise InputError(f"--heat-source {args.heat_source!r}: expected U,V,RADIUS") \
                    from None
            field = edits.rates_from_heat_source(model.shape, u, v, radius)
        else:
            from .edit.mesh_rates import rates_from_mesh

            field = rates_from_mesh(model, args.mesh, prim=args.mesh_prim)
        offset = (read_image(args.offset_image, linearize=False)[..., 0]
                  if args.offset_image else None)
        edited = edits.control_rates(model, field, min_rate=args.min_rate,
                                     max_rate=args.max_rate, offset=offset,
                                     parameters=parameters, source=sources[0])
    elif args.edit == "transfer":
        edited, report = edits.transfer(model, read_image(args.photo), align=args.align,
                                        match_brightness=not args.absolute)
    else:
        from .render.shot import parse_resolution

        size = parse_resolution(args.size)
        edited, report = synthesize(model, (size[1], size[0]), patch=args.patch,
                                    overlap=args.overlap, seed=args.seed)
    text = json.dumps({"edit": args.edit, "source": str(args.source), **report}, indent=2)
    edited.write(args.out, overwrite=args.overwrite,
                 extra_files={"edit_report.json": text + "\n"})
    if args.json:
        print(text)
    else:
        print(f"staf edit {args.edit}: wrote {args.out}")
    return 0


def cmd_publish(args) -> int:
    from .publish.asset import publish

    entry = publish(args.model_dir, args.name, args.root, for_scene=args.for_scene,
                    resolution=args.resolution)
    if args.json:
        _print_json({"entry": str(entry), "version": entry.parent.name})
    else:
        print(entry)
    return 0


def cmd_verify(args) -> int:
    from .publish.asset import verify

    result = verify(args.asset)
    if args.json:
        _print_json(result)
    else:
        print(f"{args.asset}: {result['version']} intact ({result['files']} files)")
    return 0


def cmd_env(args) -> int:
    from .core.shading.schema import environment

    env = environment()
    if args.json:
        _print_json(env)
    else:
        for name, value in env.items():
            print(f"export {name}={value}")
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo

    width, _, height = args.resolution.partition("x")
    summary = run_demo(Path(args.out), frames=args.frames, texels=args.texels,
                       resolution=(int(width), int(height)), process=args.process,
                       seed=args.seed, overwrite=args.overwrite, progress=_fit_progress(),
                       capture_progress=sys.stderr.isatty())
    if args.json:
        _print_json(summary)
    else:
        print(summary["table"])
        print(f"picture: {summary['picture']}")
        print(f"frames: {summary['frames']} (contact sheet {summary['contact_sheet']})")
    if args.gallery:
        from .gallery import run_gallery

        gallery = run_gallery(Path(args.out) / "model", Path(args.out) / "gallery",
                              seed=args.seed)
        if args.json:
            _print_json(gallery)
        else:
            for name, info in gallery["applications"].items():
                print(f"gallery {name:<24} {info['seconds']:>6.1f} s  {info['frames']}")
            print(f"gallery: {gallery['sheet']}")
    return 0


# ------------------------------------------------------------------ parser
def _add_fit_knobs(p) -> None:
    from .fit import FitOptions

    d = FitOptions()
    p.add_argument("--subset", type=int, default=d.subset_size,
                   help=f"pixels in the random subset of the iteration (default {d.subset_size})")
    p.add_argument("--iterations", type=int, default=d.iterations,
                   help=f"two-step iterations on the subset (default {d.iterations})")
    p.add_argument("--solver-iterations", type=int, default=d.solver_iterations,
                   help="Levenberg-Marquardt iterations per pixel "
                        f"(default {d.solver_iterations})")
    p.add_argument("--grid", type=int, default=d.grid,
                   help=f"candidate-interval grid points per side (default {d.grid})")
    p.add_argument("--seed", type=int, default=d.seed, help="subset seed (default 0)")
    p.add_argument("--coherence", type=int, default=d.coherence, metavar="N",
                   help="passes making neighbouring texels' rates and offsets coherent, so "
                        f"the factor maps interpolate; 0: every pixel alone (default "
                        f"{d.coherence})")
    p.add_argument("--parameters", metavar="LIST",
                   help="comma-separated parameters to fit (default all: "
                        "Kd.R,Kd.G,Kd.B,Ks,sigma); the others get a flat model")
    p.add_argument("--tile-pixels", type=int, default=d.tile_pixels, metavar="N",
                   help="pixels per band of rows, the unit of work and memory (a task on a "
                        f"cluster); does not change the result (default {d.tile_pixels})")


def _add_cluster_options(p, what: str = "run") -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help=f"{what} on this Dask cluster (e.g. tcp://host:8786)")
    group.add_argument("--workers", type=int, metavar="N",
                       help=f"{what} on a local Dask cluster of N worker processes")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="staf", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p):
        p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
        p.add_argument("--overwrite", action="store_true",
                       help="replace existing outputs (atomically)")
        return p

    fit = sub.add_parser("fit", help="fit models").add_subparsers(dest="what", required=True)
    p = common(fit.add_parser("staf", help="fit the STAF model to a TSV-BRDF folder"))
    p.add_argument("tsv_dir", type=Path)
    p.add_argument("--out", type=Path, required=True, help="model folder to write")
    p.add_argument("--report", type=Path, help="also write the JSON fit report here")
    p.add_argument("--curves", default="1",
                   help="temporal curve sets: 1 (the paper's model, default), a number, or "
                        "auto (more when one set does not explain the data)")
    _add_cluster_options(p)
    _add_fit_knobs(p)
    p.set_defaults(func=cmd_fit_staf)

    p = common(fit.add_parser("brdf", help="fit the TSV-BRDF of a calibrated capture folder"))
    p.add_argument("capture_dir", type=Path)
    p.add_argument("--out", type=Path, required=True, help="TSV-BRDF folder to write")
    p.add_argument("--texels", type=int, help="texel grid size (default: the capture's)")
    p.add_argument("--sample-size", type=float, help="sample side in metres (default 0.1)")
    p.add_argument("--mirror-exclusion", type=float, default=30.0,
                   help="frontal lights this close to the mirror direction are not used for "
                        "Kd (degrees, default 30)")
    _add_cluster_options(p)
    p.set_defaults(func=cmd_fit_brdf)

    p = common(sub.add_parser("eval", help="evaluate a STAF model (folder or published asset) "
                                           "at a global time"))
    p.add_argument("model_dir", type=Path, help="model folder, or a published asset's layer "
                                                 "or version folder")
    p.add_argument("--time", type=float, required=True,
                   help="normalized global time (0 = start, 1 = end; outside extrapolates)")
    p.add_argument("--out", type=Path, required=True, help="EXR file to write")
    p.set_defaults(func=cmd_eval)

    imp = sub.add_parser("import", help="import external data").add_subparsers(
        dest="what", required=True)
    p = common(imp.add_parser("cave", help="import a Columbia STAF database sample"))
    p.add_argument("src", type=Path, help="sample folder (tvBTFss-info.txt, TSparamNew/, SIM/)")
    p.add_argument("--out", type=Path, required=True, help="TSV-BRDF folder to write")
    p.add_argument("--model-out", type=Path, help="also import the SIM/ STAF model here")
    p.set_defaults(func=cmd_import_cave)

    from .core.synthetic import PROCESSES

    p = common(sub.add_parser("synth", help="write a synthetic TSV-BRDF sample"))
    p.add_argument("--process", choices=PROCESSES, default="drying")
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--noise", type=float, default=0.01,
                   help="noise as a fraction of each parameter's peak (default 0.01)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--truth-out", type=Path, help="also write the ground-truth model")
    p.set_defaults(func=cmd_synth)

    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="what", required=True)
    p = common(bench.add_parser("fit", help="sweep the fit's speed/accuracy knobs"))
    p.add_argument("--out", type=Path, default=Path("build/bench-fit"))
    p.add_argument("--size", type=int, default=200)
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--process", choices=PROCESSES, default="drying")
    p.add_argument("--quick", action="store_true", help="small sweep (seconds)")
    p.set_defaults(func=cmd_bench_fit)

    p = sub.add_parser("capture", help="run a time-lapse capture session")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", choices=PROCESSES, help="simulated dome with this sample family")
    src.add_argument("--port", help="serial device of the dome controller (hardware)")
    p.add_argument("--camera-adapter", help="hardware cameras: MODULE:FUNCTION returning them")
    p.add_argument("--frames", type=int, required=True, help="time frames to capture")
    p.add_argument("--interval", type=float, required=True,
                   help="seconds between the starts of consecutive frames")
    p.add_argument("--out", type=Path, required=True, help="capture folder")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted session (same command line)")
    p.add_argument("--realtime", action="store_true",
                   help="simulated sessions wait for real time between frames")
    p.add_argument("--dome", type=Path, help="dome description (JSON/TOML; default: the paper's)")
    p.add_argument("--leds", help="comma-separated LED indices (default: upper hemisphere)")
    p.add_argument("--min-elevation", type=float, default=0.0,
                   help="lowest LED elevation used, degrees (default 0)")
    p.add_argument("--white-shots", type=int, default=4,
                   help="shots of the white standard averaged per pair (default 4)")
    p.add_argument("--no-calibration", action="store_true",
                   help="skip the wand and mirror-ball captures")
    p.add_argument("--seed", type=int, default=0, help="simulation seed")
    p.add_argument("--resolution", default="128x96", help="simulated camera WIDTHxHEIGHT")
    p.add_argument("--fov", type=float, default=16.0, help="simulated cameras' field of view")
    p.add_argument("--texels", type=int, default=64, help="simulated sample texture size")
    p.add_argument("--sim-fault-rate", type=float, default=0.0,
                   help="per-byte drop and corruption probability on the simulated line")
    p.add_argument("--sim-failed-lamp", type=int, action="append", default=[],
                   help="an LED of the simulated dome that fails (repeatable)")
    p.add_argument("--sim-failed-camera", type=int, action="append", default=[],
                   help="a camera of the simulated dome that fails (repeatable)")
    _add_cluster_options(p, "merge each light's exposures")
    p.set_defaults(func=cmd_capture)

    p = sub.add_parser("calibrate", help="geometric calibration of a capture folder")
    p.add_argument("--json", action="store_true", help="print the calibration report as JSON")
    p.add_argument("capture_dir", type=Path)
    p.set_defaults(func=cmd_calibrate)

    p = common(sub.add_parser(
        "render", help="render a USD shot, or a published asset in the lookdev scene",
        description="Render a USD shot (a stage with a camera) or a published asset "
                    "(entry layer or version folder: rendered in the built-in lookdev scene) "
                    "to EXR and display-referred PNG frames; for frame ranges also a contact "
                    "sheet and an animated GIF. An unpublished model folder renders the "
                    "MaterialX validation images (--renderer glsl)."))
    p.add_argument("path", type=Path, help="USD shot, published asset or model folder")
    when = p.add_mutually_exclusive_group()
    when.add_argument("--time", type=float, help="one time code (an asset: global time)")
    when.add_argument("--frames", metavar="A:B:STEP",
                      help="time codes A to B (included) in steps of STEP")
    p.add_argument("--out", type=Path, required=True, help="folder for the frames")
    p.add_argument("--spp", type=int, default=64, help="Mitsuba samples per pixel (default 64)")
    p.add_argument("--res", metavar="WxH",
                   help="image size (default: render settings, else 512 wide)")
    p.add_argument("--renderer", choices=("mitsuba", "glsl", "storm"),
                   help="default mitsuba (a model folder: glsl)")
    p.add_argument("--camera", help="camera prim path (default: render settings, else first)")
    p.add_argument("--display", help="OCIO display for the PNGs (default: the config's)")
    p.add_argument("--view", help="OCIO view for the PNGs (default: the display's)")
    p.add_argument("--compare", action="store_true",
                   help="an asset: Mitsuba against GLSL on the lookdev sphere, with the "
                        "difference the GGX mapping explains")
    p.add_argument("--size", type=int, default=256,
                   help="model folder: lit image size (default 256)")
    p.add_argument("--incidence", type=float, default=30.0,
                   help="model folder: light incidence, degrees (default 30)")
    p.set_defaults(func=cmd_render)

    edit = sub.add_parser("edit", help="time-varying edits of a model or published asset "
                                       "(the paper's section 6); the input is left untouched"
                          ).add_subparsers(dest="edit", required=True)

    def edit_parser(name, text):
        q = common(edit.add_parser(name, help=text, description=text))
        q.add_argument("source", type=Path, help="model folder or published asset")
        q.add_argument("--out", type=Path, required=True, help="model folder to write")
        q.set_defaults(func=cmd_edit)
        return q

    q = edit_parser("normalize", "uniform evolution: R = 1, O = 0 (every pixel follows phi)")
    q.add_argument("--parameters", help="comma-separated parameters or groups (default all)")
    q = edit_parser("extrapolate", "re-time so that [0, 1] spans global times T0..T1 of the "
                                   "input (effective time clamped to J outside the capture)")
    q.add_argument("--range", required=True, metavar="T0:T1")
    q.add_argument("--clamp-map", type=Path,
                   help="also write EXR maps of when each pixel enters and leaves J")
    q = edit_parser("control", "new rate (and offset) maps from a mask (distance transform), "
                               "a rate image, a virtual heat source or a mesh's curvature")
    q.add_argument("--mask", type=Path, help="image: where change starts (drying footprints)")
    q.add_argument("--scale", type=float, default=4.0,
                   help="mask: distance in texels at which the rate halves (default 4)")
    q.add_argument("--rate-image", type=Path, help="image: the rate field itself")
    q.add_argument("--heat-source", metavar="U,V,RADIUS", help="texture point and radius (st)")
    q.add_argument("--mesh", type=Path, help="USD layer: rate from curvature x edge map")
    q.add_argument("--mesh-prim", help="the mesh prim (default the first mesh)")
    q.add_argument("--offset-image", type=Path, help="image: offsets (default 0)")
    q.add_argument("--min-rate", type=float, default=0.25)
    q.add_argument("--max-rate", type=float, default=2.0)
    q.add_argument("--parameters", help="comma-separated parameters or groups (default all)")
    q = edit_parser("transfer", "carry the time variation onto a new photograph "
                                "(A, D scaled by I_new / I_0)")
    q.add_argument("--photo", type=Path, required=True, help="the new static photograph")
    q.add_argument("--align", action="store_true",
                   help="undo a shift between the photograph and the first frame")
    q.add_argument("--absolute", action="store_true",
                   help="take the photograph's values as they are (default: match the first "
                        "frame's mean brightness)")
    q = edit_parser("synthesize", "a larger time-varying texture (image quilting of the "
                                  "first and last frames)")
    q.add_argument("--size", required=True, metavar="WxH")
    q.add_argument("--patch", type=int, help="patch size in texels (default a quarter of "
                                             "the input)")
    q.add_argument("--overlap", type=int, help="patch overlap (default a sixth of the patch)")
    q.add_argument("--seed", type=int, default=0)

    p = sub.add_parser("publish", help="publish a model folder as the next version of a USD "
                                       "asset")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("model_dir", type=Path)
    p.add_argument("--name", required=True, help="asset name (letters, digits, _)")
    p.add_argument("--root", type=Path, required=True, help="asset root folder")
    p.add_argument("--for-scene", type=Path,
                   help="publish only what this shot (USD) drives the material through")
    p.add_argument("--resolution", type=int,
                   help="largest texture size the shot needs (maps are box-filtered down)")
    p.set_defaults(func=cmd_publish)

    p = sub.add_parser("verify", help="re-check a published version against its manifest")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("asset", type=Path, help="a version folder or its entry layer")
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser("env", help="print the environment other tools need (USD plugin, "
                                   "MaterialX library)")
    p.add_argument("--json", action="store_true", help="print them as JSON")
    p.set_defaults(func=cmd_env)

    p = common(sub.add_parser("demo", help="simulated capture -> calibration -> BRDF fit -> "
                                           "STAF fit -> report"))
    p.add_argument("--out", type=Path, default=Path("build/demo"))
    p.add_argument("--frames", type=int, default=12)
    p.add_argument("--texels", type=int, default=32, help="sample texture and texel grid size")
    p.add_argument("--resolution", default="96x72", help="simulated camera WIDTHxHEIGHT")
    p.add_argument("--process", choices=PROCESSES, default="drying")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--gallery", action="store_true",
                   help="then every editing application (normalize, extrapolate, control, "
                        "transfer, synthesize, two curve sets) published and rendered")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except StafError as exc:
        print(f"staf: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("staf: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
