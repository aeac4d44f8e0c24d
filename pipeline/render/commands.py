"""The rendering stage's ``staf`` commands: ``render``, ``view``, ``scatter`` and ``eval``.

One function per command, called by :mod:`pipeline.cli.render` with the parsed
arguments; each does the whole job and returns the
:class:`~pipeline.core.outcome.Outcome` the command line shows (``view`` yields it,
then serves). Light to import: the renderers, OpenUSD and numpy load inside.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

from ..core.errors import InputError, StafError
from ..core.outcome import Outcome

#: The renderers of ``staf render --compare``'s table, in its order, as it names them.
COMPARE_LABELS = {"glsl": "MaterialX GLSL, library", "storm": "Storm, library",
                  "storm_portable": "Storm portable, no project files",
                  "glsl_portable": "MaterialX GLSL, stdlib only",
                  "cycles": "Cycles, Blender's import", "cycles_osl": "Cycles OSL, portable",
                  "exact": "exact BRDF per pixel",
                  "portable_lobe": "portable lobe per pixel"}


def render_times(frames: str | None, time: float | None) -> list[float] | None:
    """The time codes asked for (``--frames A:B:STEP`` or ``--time``); None: the shot's
    own range (an asset's lookdev times)."""
    from .shot import parse_frames

    if frames is not None:
        return parse_frames(frames)
    if time is not None:
        return [time]
    return None


def render_command(path: Path, out: Path, *, frames: str | None = None,
                   time: float | None = None, renderer: str | None = None, spp: int = 64,
                   resolution: tuple[int, int] | None = None, camera: str | None = None,
                   display: str | None = None, view: str | None = None,
                   portable: bool = False, compare: bool = False, size: int = 256,
                   incidence_deg: float = 30.0, overwrite: bool = False) -> Outcome:
    """``staf render``: a USD shot or a published asset
    (:func:`pipeline.render.shot.render`), an asset's renderers against Mitsuba
    (``compare``: :func:`pipeline.render.crosscheck.crosscheck`), or an unpublished
    model folder's MaterialX validation images (:func:`render_model_folder`).

    Returns
    -------
    Outcome
        The render's report (its warnings for stderr) and a line, or the comparison's
        report and its table.
    """
    from ..core.progress import progress_bar
    from .shot import ASSET_TIMES, render

    times = render_times(frames, time)
    if (path / "model.json").is_file():
        return render_model_folder(path, out, times or list(ASSET_TIMES), renderer=renderer,
                                   size=size, incidence_deg=incidence_deg,
                                   overwrite=overwrite)
    renderer = renderer or "mitsuba"
    if compare:
        from .crosscheck import crosscheck

        report = crosscheck(path, out, times or list(ASSET_TIMES),
                            resolution=resolution or (256, 256), spp=spp, overwrite=overwrite)
        return Outcome(report, format_compare_table(report) +
                       f"\nwrote {out / 'crosscheck.json'}")
    report = render(path, out, times, renderer=renderer, spp=spp, resolution=resolution,
                    camera=camera, display=display, view=view,
                    progress=progress_bar("render", "frame"), portable=portable,
                    overwrite=overwrite)
    seconds = [f["seconds"] for f in report["frames"]]
    return Outcome(report, f"rendered {len(seconds)} frames ({report['renderer']}, "
                           f"{report['resolution'][0]}x{report['resolution'][1]}, "
                           f"{report['spp']} spp) into {out}: {sum(seconds):.1f} s, "
                           f"{seconds[-1]:.2f} s for the last frame",
                   messages=tuple(f"warning: {w}" for w in report["warnings"]))


def format_compare_table(report: dict) -> str:
    """The table of ``staf render --compare``: per time and renderer, the per-pixel
    relative difference to the reference (:func:`pipeline.render.crosscheck.crosscheck`'s
    report)."""
    lines = [f"against {report['reference']}, per-pixel relative difference on the lit "
             "sphere",
             f"{'time':<6} {'renderer':<34} {'mean ratio':>10} {'mean':>8} {'p95':>8} "
             f"{'>25% off':>9}"]
    for row in report["times"]:
        for key, label in COMPARE_LABELS.items():
            if key in row:
                r = row[key]
                lines.append(f"{row['time']:<6g} {label:<34} {r['mean_ratio']:>10.4f} "
                             f"{r['mean']:>8.2%} {r['p95']:>8.2%} {r['over_25']:>9.2%}")
    return "\n".join(lines)


def render_model_folder(path: Path, out: Path, times, *, renderer: str | None = None,
                        size: int = 256, incidence_deg: float = 30.0,
                        overwrite: bool = False) -> Outcome:
    """An unpublished model folder: the MaterialX validation renders (issue 5),
    :func:`pipeline.render.glsl.render_model`."""
    from ..core.staf import StafModel
    from .glsl import render_model

    if renderer not in (None, "glsl"):
        raise InputError(f"{path}: a model folder renders with --renderer glsl only "
                         "(publish it for Mitsuba: staf publish)")
    model = StafModel.read(path)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise InputError(f"{out}: exists and is not empty (pass --overwrite)")
    files = render_model(model, out, times, lit_size=size, incidence_deg=incidence_deg)
    return Outcome({"out": str(out), "files": [str(f) for f in files]},
                   f"rendered {len(times)} times with MaterialX GLSL into {out}")


def view_command(asset: Path, *, port: int = 8022, host: str = "127.0.0.1",
                 compare: Path | None = None, export: Path | None = None
                 ) -> Iterator[Outcome]:
    """``staf view``: yields the page's address (a warning when it is served beyond this
    machine), then serves it (:func:`pipeline.render.web_view.make_server`) until
    interrupted; with ``export``, writes the page as static files instead
    (:func:`pipeline.render.web_view.export`) and yields where."""
    from .web_view import LOOPBACK, make_server
    from .web_view import export as export_page

    if export:
        written = export_page(asset, export, compare=compare)
        yield Outcome({"out": str(written)}, f"wrote the page into {written} (serve the "
                                             "folder with any web server)")
        return
    server = make_server(asset, port, host, compare=compare)
    try:
        host, port = server.server_address[:2]
        url = f"http://{host}:{port}/"
        warning = () if host in LOOPBACK else (
            f"warning: serving on {host}, beyond this machine: anyone who can reach it can "
            "read the asset's maps and curves",)
        yield Outcome({"url": url}, f"staf view: {asset} at {url} (Ctrl-C stops)",
                      messages=warning)
        server.serve_forever()
    finally:
        server.server_close()


def scatter_command(asset: Path, out: Path, *, count: int, rate_range: str = "1:1",
                    offset_range: str = "0:0", seed: int = 0, frames: int = 24,
                    prototype: str | None = None, overwrite: bool = False) -> Outcome:
    """``staf scatter``: a shot of ``count`` props of ``asset``, each weathering at its
    own rate and offset (:func:`pipeline.render.scatter.scatter`); the ranges as the
    command line takes them, ``A:B``."""
    from .scatter import parse_range, scatter

    summary = scatter(asset, out, count=count, rate_range=parse_range(rate_range, "rate"),
                      offset_range=parse_range(offset_range, "offset"), seed=seed,
                      frames=frames, prototype=prototype, overwrite=overwrite)
    return Outcome(summary, str(out))


def eval_command(source: Path, out: Path, *, time: float, time_scale: float = 1.0,
                 time_offset: float = 0.0, overwrite: bool = False) -> Outcome:
    """``staf eval``: the model folder or published asset ``source`` evaluated at the
    global time a prim with the time primvars sees (``time_scale * time +
    time_offset``), clamped to the physical range, written as one EXR ``out``.

    Returns
    -------
    Outcome
        The file, times, size, channels and the texels clamped per parameter (a note
        for stderr when any were).
    """
    from ..core.exr import write_exr
    from ..core.params import PARAMETER_NAMES, clamp_parameters
    from ..core.staf import StafModel

    out = Path(out)
    if out.exists() and not overwrite:
        raise StafError(f"{out}: exists (pass --overwrite)")
    source = Path(source)
    if source.suffix in (".usda", ".usd", ".usdc", ".usdz") or (source / "manifest.json").is_file():
        from ..core.shading.usd_material import read_asset

        model = read_asset(source)  # a published asset: its layer and textures alone
    else:
        model = StafModel.read(source)
    # What a prim with the time primvars sees: t' = timeScale t + timeOffset.
    effective = time_scale * time + time_offset
    if math.isfinite(time) and not math.isfinite(effective):  # (a bad --time: the parser's)
        raise InputError(f"--time-scale {time_scale} x --time {time} + --time-offset "
                         f"{time_offset} is not a finite time")
    values, counts = clamp_parameters(model.evaluate(effective, clamp=False))
    clamped = dict(zip(PARAMETER_NAMES, map(int, counts), strict=True))
    write_exr(out, {p: values[..., k] for k, p in enumerate(PARAMETER_NAMES)},
              attributes={"staf:globalTime": f"{effective:.9g}",
                          "staf:clamped": json.dumps(clamped)})
    texels = model.shape[0] * model.shape[1]
    notes = ("clamped to the physical range (Kd, Ks >= 0, sigma >= 1e-4): " + ", ".join(
        f"{p} {n} of {texels} texels" for p, n in clamped.items() if n),) \
        if any(clamped.values()) else ()
    return Outcome({"out": str(out), "time": time, "effective_time": effective,
                    "height": model.shape[0], "width": model.shape[1],
                    "channels": list(PARAMETER_NAMES), "clamped": clamped},
                   str(out), notes=notes)
