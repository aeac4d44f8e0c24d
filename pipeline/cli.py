"""The ``staf`` command line. It parses arguments and calls stage APIs; no logic lives here.

Exit status: 0 on success, 1 with a one-line reason on stderr for a user
error (bad input, impossible fit, a file that cannot be read or written), 2
for bad usage, 130 (SIGINT) or 143 (SIGTERM) when interrupted before anything
was changed; an interrupted run that had already written an output says so
and exits 0. ``staf --debug`` adds the traceback to any error.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import signal
import sys
from pathlib import Path

from .core import interrupts
from .core import sizes as S
from .core.errors import InputError, StafError


def _fit_progress():
    from .core.progress import named_progress

    return named_progress("fit", "px", unit_scale=True)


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


# ---------------------------------------------------------------- commands
def cmd_fit_staf(args) -> int:
    from concurrent.futures import ThreadPoolExecutor

    from .core.folders import check_output_dir, write_text_atomic
    from .core.tsv import TsvBrdf
    from .fit import parts as fit_parts
    from .fit.tiles import fits_in_memory

    check_output_dir(args.out, overwrite=args.overwrite, inputs=[args.tsv_dir])
    if args.report is not None and Path(args.report).is_dir():
        raise InputError(f"{args.report}: --report is a folder (give a file name)")

    distributed = bool(args.workers or args.scheduler)
    if args.curves != "1" and distributed:
        raise InputError("--workers/--scheduler run the one-curve fit only, for now "
                         "(drop them or use --curves 1)")
    try:
        curves = args.curves if args.curves == "auto" else int(args.curves)
    except ValueError:
        raise InputError(f"--curves {args.curves!r}: expected auto or a number") from None
    parts = None
    header = TsvBrdf.read_header(args.tsv_dir) if args.curves == "1" else None
    in_memory = header is None or (not distributed and fits_in_memory(header))
    with ThreadPoolExecutor(max_workers=1) as reader:
        # The frames decode (OpenEXR releases the GIL) on the other core while the
        # fit's modules import.
        stack = reader.submit(TsvBrdf.read, args.tsv_dir) if in_memory else None
        from .fit import fit_staf
        from .fit.report import format_fit_table

        tsv = stack.result() if stack is not None else None
    if header is not None and tsv is not None:
        # A stack that fits in memory is fitted from it: staging it to disk as bands
        # (and reading them back) cost more than the fit of a small sample.
        model, report = fit_staf(tsv, _fit_options(args), progress=_fit_progress())
        data = report.to_json()
    elif header is not None:
        from .core.cluster import dask_client

        # Too large to hold, or fitted on a cluster: the folder is read band by band
        # (here or on the workers), and no process holds the whole stack.
        tsv = header
        parts = fit_parts.parts_dir(args.out)
        with fit_parts.kept_for_rerun(parts, after_crash=distributed), \
                dask_client(args.scheduler, args.workers) as client:
            model, report = fit_staf(tsv, _fit_options(args), progress=_fit_progress(),
                                     client=client, parts_dir=parts)
        data = report.to_json()
    else:
        from .fit.multi import curves_json, fit_staf_curves

        model, multi = fit_staf_curves(tsv, curves, _fit_options(args),
                                       progress=_fit_progress())
        report = multi["fit"]
        full = curves_json(multi)
        data = {**full.pop("fit"), "curves": full}
    text = json.dumps(data, indent=2) + "\n"
    model.write(args.out, overwrite=args.overwrite, extra_files={"fit_report.json": text})
    if parts is not None:
        fit_parts.done(parts)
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
    from .core.cluster import dask_client
    from .core.folders import check_output_dir
    from .core.progress import progress_bar
    from .fit import parts as fit_parts
    from .fit.brdf_fit import BrdfOptions, fit_brdf, write_brdf

    check_output_dir(args.out, overwrite=args.overwrite, inputs=[args.capture_dir])
    options = BrdfOptions(texels=args.texels, sample_size_m=args.sample_size,
                          mirror_exclusion_deg=args.mirror_exclusion)
    # Per-frame results of a cluster run, kept until the folder is written: a rerun
    # after a crash picks them up.
    parts = fit_parts.parts_dir(args.out)
    with fit_parts.kept_for_rerun(parts, after_crash=True), \
            dask_client(args.scheduler, args.workers) as client:
        tsv, report = fit_brdf(args.capture_dir, options,
                               progress=progress_bar("fit brdf", "frame"), client=client,
                               parts_dir=parts)
    write_brdf(tsv, report, args.out, overwrite=args.overwrite)
    fit_parts.done(parts)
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
    if source.suffix in (".usda", ".usd", ".usdc", ".usdz") or (source / "manifest.json").is_file():
        from .core.shading.usd_material import read_asset

        model = read_asset(source)  # a published asset: its layer and textures alone
    else:
        model = StafModel.read(source)
    # What a prim with the time primvars sees: t' = timeScale t + timeOffset.
    effective = args.time_scale * args.time + args.time_offset
    if math.isfinite(args.time) and not math.isfinite(effective):  # (a bad --time: below)
        raise InputError(f"--time-scale {args.time_scale} x --time {args.time} + --time-offset "
                         f"{args.time_offset} is not a finite time")
    values, counts = clamp_parameters(model.evaluate(effective, clamp=False))
    clamped = dict(zip(PARAMETER_NAMES, map(int, counts), strict=True))
    write_exr(out, {p: values[..., k] for k, p in enumerate(PARAMETER_NAMES)},
              attributes={"staf:globalTime": f"{effective:.9g}",
                          "staf:clamped": json.dumps(clamped)})
    if args.json:
        _print_json({"out": str(out), "time": args.time, "effective_time": effective,
                     "height": model.shape[0],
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
    if args.json:
        _print_json({"tsv": str(args.out), "truth": str(args.truth_out) if args.truth_out
                     else None, "process": args.process, "height": args.size,
                     "width": args.size, "frames": args.frames, "noise": args.noise,
                     "seed": args.seed})
    else:
        print(args.out)
    return 0


def cmd_compile_kernels(args) -> int:
    from .capture.camera import compile_kernels as compile_capture_kernels
    from .capture.sim_dome import compile_kernels as compile_simulator_kernels
    from .fit.staf_fit import compile_kernels

    seconds = compile_kernels() + compile_capture_kernels() + compile_simulator_kernels()
    if args.json:
        _print_json({"seconds": round(seconds, 2)})
    else:
        print(f"compiled (or found cached) the fits' and the capture's kernels in "
              f"{seconds:.1f} s")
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
    from .capture.run import check_capture, check_fault_rate, run_capture
    from .capture.session import retry_totals, units_done
    from .capture.sim_controller import FaultPlan

    faults = None
    rate = check_fault_rate(args.sim_fault_rate)
    if rate or args.sim_failed_lamp or args.sim_failed_camera:
        # The rate is the line's frame error rate, in each direction.
        faults = FaultPlan(seed=args.seed, damage_rx=rate, damage_tx=rate,
                           failed_lamps=frozenset(args.sim_failed_lamp),
                           failed_cameras=frozenset(args.sim_failed_camera))
    leds = None
    if args.leds is not None:
        try:
            leds = [int(v) for v in args.leds.split(",")]
        except ValueError:
            raise InputError(f"--leds: expected comma-separated LED indices such as 80,84,95, "
                             f"got {args.leds!r}") from None
    try:
        resolution = _size(args.resolution)
    except argparse.ArgumentTypeError as exc:
        raise InputError(f"--resolution: {exc}") from None
    settings = dict(
        frames=args.frames, interval_s=args.interval, sim=args.sim, port=args.port,
        camera_adapter=args.camera_adapter, dome_file=args.dome, resume=args.resume,
        realtime=args.realtime, seed=args.seed, resolution=resolution, fov_deg=args.fov,
        texels=args.texels, leds=leds, min_elevation_deg=args.min_elevation,
        white_shots=args.white_shots, calibration=not args.no_calibration, faults=faults,
        **({"stage_repeatability_m": args.stage_repeatability}
           if args.stage_repeatability is not None else {}),
        **({"optics": _ideal_optics()} if args.sim_ideal_optics else {}))
    check_capture(args.out, **settings)  # before the cluster: a refusal leaves nothing
    from .core.cluster import dask_client

    try:
        with dask_client(args.scheduler, args.workers) as client:
            manifest = run_capture(args.out, **settings, progress=sys.stderr.isatty(),
                                   client=client)
    except KeyboardInterrupt:
        # Units are committed one by one: what was captured is kept, whole, for --resume.
        done, planned = units_done(args.out)
        if not planned:
            raise
        stopped_by = interrupts.pending()
        interrupts.acknowledge()
        print(f"staf: interrupted after {done} of {planned} units in {args.out} (complete "
              "units kept; the same command with --resume continues)", file=sys.stderr)
        return interrupts.EXIT_STATUS.get(stopped_by, 130)  # stopped, not done
    units = manifest["units"]
    summary = {"out": str(args.out), "units": len(units),
               "images": sum(u["images"] for u in units),
               "faults": sorted({f for u in units for f in u["faults"]}),
               **retry_totals(units)}
    if args.json:
        _print_json(summary)
    else:
        print(f"captured {summary['units']} units ({summary['images']} images) into {args.out}")
        if summary["retries"]:
            kinds = ", ".join(f"{k} {n}" for k, n in summary["retries_by_kind"].items())
            print(f"  line: {summary['retries']} frames resent in {summary['exchanges']} "
                  f"exchanges ({kinds})")
        for fault in summary["faults"]:
            print(f"  fault: {fault}")
    return 0


def _ideal_optics():
    from .capture.sim_dome import Optics

    return Optics.ideal()


def cmd_calibrate(args) -> int:
    from .capture.calibration import calibrate_capture

    calibration = calibrate_capture(args.capture_dir, distortion=not args.pinhole)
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


def _render_times(args) -> list[float] | None:
    """The time codes asked for; None: the shot's own range (an asset's lookdev times)."""
    from .render.shot import parse_frames

    if args.frames is not None:
        return parse_frames(args.frames)
    if args.time is not None:
        return [args.time]
    return None


def cmd_render(args) -> int:
    from .core.progress import progress_bar
    from .render.shot import ASSET_TIMES, render

    times = _render_times(args)
    resolution = args.res
    if (args.path / "model.json").is_file():
        return _render_model_folder(args, times or list(ASSET_TIMES))
    args.renderer = args.renderer or "mitsuba"
    if args.compare:
        from .render.crosscheck import crosscheck

        report = crosscheck(args.path, args.out, times or list(ASSET_TIMES),
                            resolution=resolution or (256, 256),
                            spp=args.spp, overwrite=args.overwrite)
        if args.json:
            _print_json(report)
        else:
            print(f"against {report['reference']}, per-pixel relative difference on the lit "
                  "sphere")
            print(f"{'time':<6} {'renderer':<34} {'mean ratio':>10} {'mean':>8} {'p95':>8} "
                  f"{'>25% off':>9}")
            names = {"glsl": "MaterialX GLSL, library", "storm": "Storm, library",
                     "storm_portable": "Storm portable, no project files",
                     "glsl_portable": "MaterialX GLSL, stdlib only",
                     "cycles": "Cycles, Blender's import", "cycles_osl": "Cycles OSL, portable",
                     "exact": "exact BRDF per pixel",
                     "portable_lobe": "portable lobe per pixel"}
            for row in report["times"]:
                for key, label in names.items():
                    if key in row:
                        r = row[key]
                        print(f"{row['time']:<6g} {label:<34} {r['mean_ratio']:>10.4f} "
                              f"{r['mean']:>8.2%} {r['p95']:>8.2%} {r['over_25']:>9.2%}")
            print(f"wrote {args.out / 'crosscheck.json'}")
        return 0
    report = render(args.path, args.out, times, renderer=args.renderer, spp=args.spp,
                    resolution=resolution, camera=args.camera, display=args.display,
                    view=args.view, progress=progress_bar("render", "frame"),
                    portable=args.portable, overwrite=args.overwrite)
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


def cmd_view(args) -> int:
    from .render.web_view import export, make_server

    if args.export:
        out = export(args.asset, args.export, compare=args.compare)
        if args.json:
            _print_json({"out": str(out)})
        else:
            print(f"wrote the page into {out} (serve the folder with any web server)")
        return 0
    from .render.web_view import LOOPBACK

    server = make_server(args.asset, args.port, args.host, compare=args.compare)
    host, port = server.server_address[:2]
    url = f"http://{host}:{port}/"
    if host not in LOOPBACK:
        print(f"staf: warning: serving on {host}, beyond this machine: anyone who can reach "
              "it can read the asset's maps and curves", file=sys.stderr)
    if args.json:
        _print_json({"url": url})
    else:
        print(f"staf view: {args.asset} at {url} (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    finally:
        server.server_close()
    return 0


def cmd_scatter(args) -> int:
    from .render.scatter import parse_range, scatter

    summary = scatter(args.asset, args.out, count=args.count,
                      rate_range=parse_range(args.rate_range, "rate"),
                      offset_range=parse_range(args.offset_range, "offset"), seed=args.seed,
                      frames=args.frames, prototype=args.on, overwrite=args.overwrite)
    if args.json:
        _print_json(summary)
    else:
        print(args.out)
    return 0


def cmd_edit(args) -> int:
    from .edit.run import EditOptions, run_edit

    options = {"parameters": tuple(p.strip() for p in args.parameters.split(",") if p.strip())
               if getattr(args, "parameters", None) else None}
    if args.edit == "extrapolate":
        t0, _, t1 = args.range.partition(":")
        try:
            options["range"] = (float(t0), float(t1))
        except ValueError:
            raise InputError(f"--range {args.range!r}: expected T0:T1") from None
    if getattr(args, "heat_source", None) is not None:
        try:
            u, v, radius = (float(x) for x in args.heat_source.split(","))
        except ValueError:
            raise InputError(f"--heat-source {args.heat_source!r}: expected U,V,RADIUS") \
                from None
        options["heat_source"] = (u, v, radius)
    for key in ("clamp_map", "mask", "scale", "rate_image", "mesh", "mesh_prim",
                "offset_image", "min_rate", "max_rate", "photo", "align", "absolute", "size",
                "patch", "overlap", "seed"):
        if getattr(args, key, None) is not None:
            options[key] = getattr(args, key)
    report = run_edit(args.edit, args.source, args.out, EditOptions(**options),
                      overwrite=args.overwrite)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"staf edit {args.edit}: wrote {args.out}")
    return 0


def cmd_publish(args) -> int:
    from .publish.asset import publish

    entry = publish(args.model_dir, args.name, args.root, for_scene=args.for_scene,
                    resolution=args.resolution, preview_keyframes=args.preview_keyframes,
                    preview_size=args.preview_size)
    packaged = None
    if args.usdz:
        from .publish.package import package

        try:
            packaged = package(entry)
        except StafError as exc:  # the version stands: say so, not just what failed
            raise type(exc)(f"{entry.parent}: published, but not packaged: {exc}") from None
    if args.json:
        _print_json({"entry": str(entry), "version": entry.parent.name,
                     **({"package": str(packaged)} if packaged else {})})
    else:
        print(entry)
        if packaged:
            print(packaged)
    return 0


def cmd_trim(args) -> int:
    from .publish.asset import trim

    entry = trim(args.asset, args.scene, resolution=args.resolution)
    report = json.loads((entry.parent / "report.json").read_text())["trim"]
    if args.json:
        _print_json({"entry": str(entry), "version": entry.parent.name,
                     "bytes_left_out": report["bytes_left_out"]})
        return 0
    print(entry)
    left_out = report["bytes_left_out"]
    print(f"left out {left_out / 2**20:.2f} MiB of the maps and curves (texels "
          f"{'x'.join(map(str, report['shape']))})" if left_out > 0 else
          "left out nothing: the shot reaches every curve sample at full resolution")
    return 0


def cmd_verify(args) -> int:
    from .publish.asset import verify_stream
    from .publish.package import verify_package

    if args.asset.suffix == ".usdz":
        if args.repair:
            raise InputError(f"{args.asset}: --repair mends a stream's latest pointer; a "
                             "package is never changed")
        result = verify_package(args.asset)
    else:
        result = verify_stream(args.asset, repair=args.repair)
    if args.json:
        _print_json(result)
        return 0
    print(f"{args.asset}: {result['version']} intact ({result['files']} files)")
    if result.get("repaired"):
        was, now = result["repaired"]
        print(f"{args.asset}: latest pointed to {was}; now to {now}")
    return 0


def cmd_package(args) -> int:
    from .publish.package import package

    path = package(args.asset, args.out)
    if args.json:
        _print_json({"path": str(path), "bytes": path.stat().st_size})
    else:
        print(path)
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

    summary = run_demo(Path(args.out), frames=args.frames, texels=args.texels,
                       resolution=args.resolution, process=args.process,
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
    p.add_argument("--subset", type=_int_in(1, S.MAX_SIDE**2), default=d.subset_size,
                   help=f"pixels in the random subset of the iteration (default {d.subset_size})")
    p.add_argument("--iterations", type=_int_in(0, S.MAX_ITERATIONS), default=d.iterations,
                   help=f"two-step iterations on the subset (default {d.iterations})")
    p.add_argument("--solver-iterations", type=_int_in(1, S.MAX_ITERATIONS),
                   default=d.solver_iterations,
                   help="Levenberg-Marquardt iterations per pixel "
                        f"(default {d.solver_iterations})")
    p.add_argument("--grid", type=_int_in(0, 1024), default=d.grid,
                   help=f"candidate-interval grid points per side (default {d.grid})")
    p.add_argument("--seed", type=_int_in(0, S.MAX_SEED), default=d.seed,
                   help="subset seed (default 0)")
    p.add_argument("--coherence", type=_int_in(0, 100), default=d.coherence, metavar="N",
                   help="passes making neighbouring texels' rates and offsets coherent, so "
                        f"the factor maps interpolate; 0: every pixel alone (default "
                        f"{d.coherence})")
    p.add_argument("--parameters", metavar="LIST",
                   help="comma-separated parameters to fit (default all: "
                        "Kd.R,Kd.G,Kd.B,Ks,sigma); the others get a flat model")
    p.add_argument("--tile-pixels", type=_int_in(1, S.MAX_SIDE**2), default=d.tile_pixels,
                   metavar="N",
                   help="pixels per band of rows, the unit of work and memory (a task on a "
                        f"cluster); does not change the result (default {d.tile_pixels})")


def _add_cluster_options(p, what: str = "run") -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help=f"{what} on this Dask cluster (e.g. tcp://host:8786)")
    group.add_argument("--workers", type=_int_in(1, S.MAX_WORKERS), metavar="N",
                       help=f"{what} on a local Dask cluster of N worker processes")


def _size(text: str) -> tuple[int, int]:
    """An argparse type: ``WIDTHxHEIGHT`` (:func:`pipeline.core.sizes.parse_size`)."""
    from .core.sizes import parse_size

    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _times(text: str) -> tuple[float, ...]:
    """An argparse type: comma-separated finite global times (``0,0.5,1``)."""
    try:
        times = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected times like 0,0.5,1") from None
    if not times or not all(math.isfinite(t) for t in times):
        raise argparse.ArgumentTypeError(f"{text!r}: expected finite times like 0,0.5,1")
    return times


def _int_in(low: int, high: int):
    """An argparse type: an integer in ``low..high`` (the bound named when refused)."""

    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{value} is outside {low}..{high}")
        return value

    return integer


def _real_in(low: float, high: float, *, open_low: bool = False):
    """An argparse type: a finite number in ``low..high`` (above ``low`` when
    ``open_low``), the bound named when refused."""

    def number(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if not (low < value if open_low else low <= value) or value > high:
            side = "above" if open_low else "from"
            raise argparse.ArgumentTypeError(f"{value:g} is outside the range ({side} {low:g} "
                                             f"to {high:g})")
        return value

    return number


#: A negative number is a value, not an option: ``--time -1e3``, ``--offset -.5``, ``-inf``
#: (argparse's own test knows ``-1`` and ``-.5`` only, and took ``-1e3`` for an option).
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$",
                              re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line, like every other error (``--help`` shows the usage);
    no abbreviated options (``--frame`` is not ``--frames``); negative numbers as
    values."""

    def __init__(self, *args, **kwargs):
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from importlib.metadata import PackageNotFoundError, version

    parser = _Parser(prog="staf", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true",
                        help="on an error, show the traceback as well as the one-line reason")
    try:
        release = version("staf-pipeline")
    except PackageNotFoundError:  # run from a source tree that was never installed
        release = "unknown (not installed)"
    parser.add_argument("--version", action="version", version=f"staf {release}")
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
    p.add_argument("--texels", type=_int_in(1, S.MAX_SIDE),
                   help="texel grid size (default: the capture's)")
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
    p.add_argument("--time", type=_real_in(-S.MAX_TIME, S.MAX_TIME), required=True,
                   help="normalized global time (0 = start, 1 = end; outside extrapolates)")
    p.add_argument("--time-scale", type=_real_in(-S.MAX_TIME, S.MAX_TIME), default=1.0,
                   help="as a prim's primvars:staf_timeScale (default 1): evaluates at "
                        "time-scale x time + time-offset")
    p.add_argument("--time-offset", type=_real_in(-S.MAX_TIME, S.MAX_TIME), default=0.0,
                   help="as a prim's primvars:staf_timeOffset (default 0)")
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
    p.add_argument("--size", type=_int_in(1, S.MAX_SIDE), default=64)
    p.add_argument("--frames", type=_int_in(1, S.MAX_FRAMES), default=30)
    p.add_argument("--noise", type=_real_in(0.0, 1.0), default=0.01,
                   help="noise as a fraction of each parameter's peak (default 0.01)")
    p.add_argument("--seed", type=_int_in(0, S.MAX_SEED), default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--truth-out", type=Path, help="also write the ground-truth model")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("compile-kernels",
                       help="compile the BRDF fit's and the capture's numba kernels into "
                            "their cache and check the STAF fit's compiled ones, once per "
                            "machine (make setup runs it; a farm node's image should too)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=cmd_compile_kernels)

    bench = sub.add_parser("bench", help="benchmarks").add_subparsers(dest="what", required=True)
    p = common(bench.add_parser("fit", help="sweep the fit's speed/accuracy knobs"))
    p.add_argument("--out", type=Path, default=Path("build/bench-fit"))
    p.add_argument("--size", type=_int_in(1, S.MAX_SIDE), default=200)
    p.add_argument("--frames", type=_int_in(1, S.MAX_FRAMES), default=30)
    p.add_argument("--process", choices=PROCESSES, default="drying")
    p.add_argument("--quick", action="store_true", help="small sweep (seconds)")
    p.set_defaults(func=cmd_bench_fit)

    p = sub.add_parser("capture", help="run a time-lapse capture session")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", choices=PROCESSES, help="simulated dome with this sample family")
    src.add_argument("--port", help="serial device of the dome controller (hardware)")
    p.add_argument("--camera-adapter", help="hardware cameras: MODULE:FUNCTION returning them")
    p.add_argument("--frames", type=_int_in(1, S.MAX_FRAMES), required=True,
                   help="time frames to capture")
    p.add_argument("--interval", type=_real_in(0.0, S.MAX_TIME), required=True,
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
    p.add_argument("--white-shots", type=_int_in(1, 256), default=4,
                   help="shots of the white standard averaged per pair (default 4)")
    p.add_argument("--stage-repeatability", type=float, metavar="METRES",
                   help="the wand stage's repeatability, one standard deviation (its data "
                        "sheet's; default the dome's stage, 2e-5 m): the calibration's "
                        "prior on each wand position")
    p.add_argument("--no-calibration", action="store_true",
                   help="skip the wand, board and mirror-ball captures")
    p.add_argument("--sim-ideal-optics", action="store_true",
                   help="simulated pinhole cameras with linear sensors (default: each with "
                        "its own distorted lens, vignetting and response curve)")
    p.add_argument("--seed", type=_int_in(0, S.MAX_SEED), default=0, help="simulation seed")
    p.add_argument("--resolution", default="128x96", help="simulated camera WIDTHxHEIGHT")
    p.add_argument("--fov", type=_real_in(0.0, 179.0, open_low=True), default=16.0,
                   help="simulated cameras' field of view")
    p.add_argument("--texels", type=_int_in(1, S.MAX_SIDE), default=64,
                   help="simulated sample texture size")
    p.add_argument("--sim-fault-rate", type=float, default=0.0,
                   help="fraction of frames damaged on the simulated line (a byte lost or "
                        "a bit flipped), each direction, 0 to 1 (default 0)")
    p.add_argument("--sim-failed-lamp", type=_int_in(0, 1 << 20), action="append", default=[],
                   help="an LED of the simulated dome that fails (repeatable)")
    p.add_argument("--sim-failed-camera", type=_int_in(0, 1 << 20), action="append", default=[],
                   help="a camera of the simulated dome that fails (repeatable)")
    _add_cluster_options(p, "merge each light's exposures")
    p.set_defaults(func=cmd_capture)

    p = sub.add_parser("calibrate", help="geometric calibration of a capture folder")
    p.add_argument("--json", action="store_true", help="print the calibration report as JSON")
    p.add_argument("--pinhole", action="store_true",
                   help="ignore the lenses' distortion (pinhole cameras), to compare")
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
    when.add_argument("--time", type=_real_in(-S.MAX_TIME, S.MAX_TIME),
                      help="one time code (an asset: global time)")
    when.add_argument("--frames", metavar="A:B:STEP",
                      help="time codes A to B (included) in steps of STEP (default: a "
                           "shot's own frame range, one frame per time code; an asset: "
                           "0, 0.5, 1)")
    p.add_argument("--out", type=Path, required=True, help="folder for the frames")
    p.add_argument("--spp", type=_int_in(1, S.MAX_SPP), default=64,
                   help="Mitsuba and Cycles samples per pixel (default 64)")
    p.add_argument("--res", metavar="WxH", type=_size,
                   help="image size (default: render settings, else 512 wide)")
    p.add_argument("--renderer", choices=("mitsuba", "glsl", "storm", "cycles", "cycles-osl"),
                   help="default mitsuba (a model folder: glsl); cycles: Blender's USD "
                        "import (the UsdPreviewSurface fallback), cycles-osl: the portable "
                        "network through Cycles' OSL")
    p.add_argument("--portable", action="store_true",
                   help="storm, glsl: render as a renderer without this project's files "
                        "(the standard-library network; Storm with none of the project's "
                        "files on its paths)")
    p.add_argument("--camera", help="camera prim path (default: render settings, else first)")
    p.add_argument("--display", help="OCIO display for the PNGs (default: the config's)")
    p.add_argument("--view", help="OCIO view for the PNGs (default: the display's)")
    p.add_argument("--compare", action="store_true",
                   help="an asset: Mitsuba against Storm (library and portable networks) "
                        "and MaterialX GLSL on the lookdev sphere, with what the portable "
                        "lobe explains per pixel")
    p.add_argument("--size", type=_int_in(1, S.MAX_SIDE), default=256,
                   help="model folder: lit image size (default 256)")
    p.add_argument("--incidence", type=_real_in(0.0, 90.0), default=30.0,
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
    q.add_argument("--size", required=True, metavar="WxH", type=_size)
    q.add_argument("--patch", type=_int_in(2, S.MAX_SIDE),
                   help="patch size in texels (default a quarter of the input)")
    q.add_argument("--overlap", type=_int_in(0, S.MAX_SIDE),
                   help="patch overlap (default a sixth of the patch)")
    q.add_argument("--seed", type=_int_in(0, S.MAX_SEED), default=0)

    p = sub.add_parser(
        "view", help="lookdev in the browser: serve a page that scrubs a published asset's time",
        description="Serve a page on localhost that draws a published asset with the ESSL "
                    "MaterialX generates from its own network (WebGL2): time slider and "
                    "play, light, environment, exposure, per-parameter views, another "
                    "version side by side, the shot primvars' time scale and offset.")
    p.add_argument("asset", type=Path, help="a version's entry layer or folder")
    p.add_argument("--port", type=_int_in(0, 65535), default=8022,
                   help="port (default 8022; 0: any free)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default "
                                                       "127.0.0.1: this machine only)")
    p.add_argument("--compare", type=Path, help="another version, drawn side by side")
    p.add_argument("--export", type=Path, metavar="DIR",
                   help="write the page as static files into DIR (a new folder) instead")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("scatter", help="write a shot of many props from one asset, each "
                                       "weathering at its own rate and offset")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("asset", type=Path,
                   help="a version's entry layer or folder, or the latest pointer NAME.usda")
    p.add_argument("--out", type=Path, required=True, help="the shot (.usda) to write")
    p.add_argument("--count", type=_int_in(1, S.MAX_INSTANCES), required=True,
                   help="number of props (instances)")
    p.add_argument("--rate-range", default="1:1", metavar="A:B",
                   help="each prop's time scale, uniform in [A, B] (default 1:1)")
    p.add_argument("--offset-range", default="0:0", metavar="A:B",
                   help="each prop's time offset, uniform in [A, B] (default 0:0; a "
                        "negative A as --offset-range=-0.3:0.3)")
    p.add_argument("--seed", type=_int_in(0, S.MAX_SEED), default=0)
    p.add_argument("--frames", type=_int_in(1, S.MAX_FRAMES), default=24,
                   help="time codes 1..N; the global time runs from 0 to 1 over them")
    p.add_argument("--on", metavar="LAYER[:/PRIM]",
                   help="instance this prop (the layer's default prim or PRIM; its meshes "
                        "need st) instead of a card of the sample's aspect")
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_scatter)

    p = sub.add_parser("publish", help="publish a model folder as the next version of a USD "
                                       "asset")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("model_dir", type=Path)
    p.add_argument("--name", required=True, help="asset name (letters, digits, _)")
    p.add_argument("--root", type=Path, required=True, help="asset root folder")
    p.add_argument("--for-scene", type=Path,
                   help="publish only what this shot (USD) drives the material through, into "
                        "ROOT/NAME/shots/SHOT (latest stays the full asset)")
    p.add_argument("--resolution", type=_int_in(1, S.MAX_SIDE),
                   help="largest texture size the shot needs (coarser maps fitted; default "
                        "with a scene: what its cameras need, in texels per pixel)")
    p.add_argument("--usdz", action="store_true",
                   help="then package the new version as one .usdz (as staf package does)")
    p.add_argument("--preview-keyframes", metavar="T,T,...", type=_times,
                   default="0,0.25,0.5,0.75,1",
                   help="global times of the UsdPreviewSurface fallback's baked maps (default "
                        "0,0.25,0.5,0.75,1; the preview time 0.5 is always among them)")
    p.add_argument("--preview-size", type=_int_in(1, S.MAX_SIDE), default=256,
                   help="largest side of the fallback's maps, in texels (default 256)")
    p.set_defaults(func=cmd_publish)

    p = sub.add_parser("trim", help="trim a published version for a shot into "
                                    "ROOT/NAME/shots/SHOT (latest stays the full asset)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("asset", type=Path,
                   help="a version's entry layer or folder, or the latest pointer NAME.usda")
    p.add_argument("--scene", type=Path, required=True,
                   help="the shot (USD) whose frames decide what is kept")
    p.add_argument("--resolution", type=_int_in(1, S.MAX_SIDE),
                   help="largest texture size the shot needs (coarser maps fitted; default "
                        "with a scene: what its cameras need, in texels per pixel)")
    p.set_defaults(func=cmd_trim)

    p = sub.add_parser("verify", help="re-check a published version against its manifest")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--repair", action="store_true",
                   help="an asset or shot stream whose latest pointer lags its highest "
                        "version (a publish killed between the two): point it there")
    p.add_argument("asset", type=Path,
                   help="a version folder or its entry layer; an asset or shot stream "
                        "folder or its latest pointer (its latest version, and the pointer "
                        "checked to be on the highest); a .usdz package")
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser("package", help="write a published version as one .usdz file, beside "
                                       "the versions (ROOT/NAME/packages/NAME_vNNN.usdz)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("asset", type=Path,
                   help="a version folder or its entry layer, or the asset folder or latest "
                        "pointer NAME.usda (its latest version)")
    p.add_argument("--out", type=Path, help="the package file (.usdz; never replaced)")
    p.set_defaults(func=cmd_package)

    p = sub.add_parser("env", help="print the environment other tools need (USD plugin, "
                                   "MaterialX library)")
    p.add_argument("--json", action="store_true", help="print them as JSON")
    p.set_defaults(func=cmd_env)

    p = common(sub.add_parser("demo", help="simulated capture -> calibration -> BRDF fit -> "
                                           "STAF fit -> report"))
    p.add_argument("--out", type=Path, default=Path("build/demo"))
    p.add_argument("--frames", type=_int_in(1, S.MAX_FRAMES), default=12)
    p.add_argument("--texels", type=_int_in(1, S.MAX_SIDE), default=32,
                   help="sample texture and texel grid size")
    p.add_argument("--resolution", default="96x72", type=_size,
                   help="simulated camera WIDTHxHEIGHT")
    p.add_argument("--process", choices=PROCESSES, default="drying")
    p.add_argument("--seed", type=_int_in(0, S.MAX_SEED), default=0)
    p.add_argument("--gallery", action="store_true",
                   help="then every editing application (normalize, extrapolate, control, "
                        "transfer, synthesize, two curve sets) published and rendered")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    status = _main(argv)
    if argv is None:  # the staf command: its outcome is decided, a late Ctrl-C changes nothing
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if interrupts.received() is not None:  # stopped: its outputs settled and said
            interrupts.exit_now(status)
    return status


def _main(argv: list[str] | None) -> int:
    interrupts.install()
    # Start-up (parsing, whose types import stage modules, and OpenUSD's modules, whose
    # loader swallows a Ctrl-C) changes nothing: in the staf process an interrupt there
    # ends it at once; in a caller's it is held and raised after.
    with interrupts.starting() if argv is None else interrupts.held():
        args = build_parser().parse_args(argv)
        if args.command in USD_COMMANDS:
            # A module's dependencies (pxr.Sdr under UsdShade) load on its first import.
            import pxr.Sdr
            import pxr.Usd
            import pxr.UsdGeom
            import pxr.UsdLux
            import pxr.UsdRender
            import pxr.UsdShade
            import pxr.UsdUtils
            import pxr.UsdValidation  # noqa: F401
    try:
        interrupts.check()
        status = args.func(args)
    except KeyboardInterrupt:
        return _interrupted(interrupts, finished=False)
    except Exception as exc:
        if interrupts.pending() is not None and not args.debug:
            # A library turned the interrupt into an error of its own (pybind11: an
            # ImportError "initialization failed" when Ctrl-C lands in a module's init).
            return _interrupted(interrupts)
        if args.debug:
            raise
        if isinstance(exc, StafError | OSError):
            print(f"staf: error: {_one_line(exc, _output_of(args))}", file=sys.stderr)
        elif type(exc).__module__.startswith("pxr") and type(exc).__name__ == "ErrorException":
            print(f"staf: error: {_usd_reason(exc)}", file=sys.stderr)
        else:  # a bug: one line, and the way to the traceback
            print(f"staf: internal error: {type(exc).__name__}: {_one_line(exc)} (a bug; "
                  "rerun with staf --debug for the traceback)", file=sys.stderr)
        return 1
    if interrupts.pending() is not None:  # held by its last commit, or swallowed by a library
        return _interrupted(interrupts, finished=True)
    return status


#: A working name: ``.NAME.staging-*``, ``.NAME.old-*``, ``.NAME.parts``, or a temporary
#: file ``.STEM.tmp-HOST-PID-XXXXXXXX.SUFFIX`` (:func:`pipeline.core.folders.atomic_output_file`).
_WORKING_NAME = re.compile(r"^\.(?P<name>.+?)\.(?:staging-|old-|parts$|tmp-.+-\d+-[0-9a-f]{8})"
                           r"(?P<suffix>.*)$")


def _user_path(path) -> str:
    """``path`` as the user named it: a hidden working name (a staging folder, a fit's
    parts, a temporary file) is shown as the output it stands for."""
    parts = list(Path(path).parts)
    for i, part in enumerate(parts):
        if part.startswith(".staging-"):  # a publish's: the asset folder it publishes into
            return str(Path(*parts[:i])) if i else "."
        m = _WORKING_NAME.match(part)
        if m:
            suffix = m["suffix"] if "tmp" in part and m["suffix"].startswith(".") else ""
            return str(Path(*parts[:i], m["name"] + suffix))
    return str(path)


#: Commands that open USD stages (their first import of pxr is made uninterruptible).
USD_COMMANDS = frozenset({"publish", "trim", "render", "edit", "eval", "verify", "package",
                          "scatter", "demo"})


def _usd_reason(exc: Exception) -> str:
    """An OpenUSD error (``Tf.ErrorException``: "Error in 'func' at line N in file F :
    'reason'" per error) as one line: its first reason and the file it names last."""
    from .core.usd_stage import usd_error_reasons

    reasons = usd_error_reasons(exc)
    files = re.findall(r"(/[^\s'\"]+)", " ".join(reasons))
    where = _user_path(files[-1]) + ": " if files else ""
    return f"{where}OpenUSD: {reasons[0]}"


def _output_of(args) -> str | None:
    """The output a command writes, to name when a write fails without naming its file."""
    for key in ("out", "root", "report"):
        if getattr(args, key, None):
            return str(getattr(args, key))
    return None


def _one_line(exc: BaseException, output: str | None = None) -> str:
    """An exception as the one line the user reads: an OSError names its file(s) (or the
    command's output), working names inside the text are shown as their outputs."""
    if isinstance(exc, OSError) and exc.strerror:
        files = " -> ".join(_user_path(f) for f in (exc.filename, exc.filename2)
                            if f is not None)
        if not files and output:
            files = f"writing {output}"
        text = f"{files}: {exc.strerror}" if files else exc.strerror
    else:
        text = str(exc) or type(exc).__name__
        text = re.sub(r"([^\s\"'()]*/\.[^\s\"'()]*?)([.,;:]?)(?=[\s\"'()]|$)",
                      lambda m: _user_path(m[1]) + m[2], text)
    return " ".join(text.split())


def _interrupted(interrupts, finished: bool = False) -> int:
    """Exit of an interrupted run: 0 when it ran to its end anyway (the signal waited for
    its last commit); else 130 (143 for SIGTERM), naming the outputs it had committed
    (complete, kept: a capture's units for ``--resume``) or saying it changed nothing. A
    farm that stops a job half-way must not see it succeed."""
    kept = interrupts.committed()
    sig = interrupts.pending()
    if kept:
        print(f"staf: interrupted after writing {', '.join(map(str, kept))} (complete; "
              f"kept){'' if finished else '; the rest was not done'}", file=sys.stderr)
    else:
        print(interrupts.NOTHING_CHANGED, file=sys.stderr)
    if finished and kept:
        return 0
    return interrupts.EXIT_STATUS.get(sig, 130)


if __name__ == "__main__":
    sys.exit(main())
