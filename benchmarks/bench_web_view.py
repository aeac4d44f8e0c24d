"""Lookdev in the browser: load time and frame rate of `staf view` in headless Chromium.

Issue 22's "Must show": a published 400x400 asset (``--texels``) served by
:func:`pipeline.render.web_view.make_server` and opened in Debian's Chromium (headless,
WebGL2 on SwiftShader: software GL on the CPU, as on this machine), reporting

* the server's preparation (every view's ESSL from the asset's network, the
  textures read as stored), the page's load (navigation to the first frame: the
  fetches, the texture uploads, the first program's compile and link);
* milliseconds a frame at 1024x1024 (and 512, 256) for the shaded view and an unlit
  one (``Kd``: the same STAF texture reads without the BSDF), each frame finished
  before the next; and Storm's seconds per frame of the same view at 1024x1024
  (``staf render --renderer storm --layout sphere``) in the same run, as the baseline;
* a contact sheet of the page (``--sheet``).

Output: ``bench_web_view.json`` under ``--work`` (or ``--out``; default
``build/bench-web-view``).

``--smoke``: a 32x32 asset, one page load at 64x64, 2 frames timed at 64x64 only, and
Storm's baseline at 64x64 (the same page, views, timing and ratio; the suite runs it).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.core.synthetic import make_truth  # noqa: E402
from pipeline.publish.asset import publish  # noqa: E402
from pipeline.render import web_view  # noqa: E402


def _asset(work: Path, texels: int) -> tuple[Path, Path]:
    """v001 of a rusting sample, and v002 of it rusting 1.5 times as fast."""
    from pipeline.core.staf import StafModel

    layers = [work / "assets" / "rust" / f"v00{k}" / "rust.usda" for k in (1, 2)]
    if not all(layer.is_file() for layer in layers):
        import shutil

        for stale in ("assets", "model", "faster"):
            shutil.rmtree(work / stale, ignore_errors=True)
        model = make_truth("rusting", (texels, texels), seed=3)
        model.write(work / "model")
        publish(work / "model", "rust", work / "assets")
        faster = StafModel.read(work / "model")
        faster.R = faster.R * 1.5
        faster.write(work / "faster")
        publish(work / "faster", "rust", work / "assets")
    return layers[0], layers[1]


def _page(browser, url):
    page = browser.new_page(viewport={"width": 1240, "height": 520})
    start = time.perf_counter()
    page.goto(url)
    page.evaluate("window.stafView.ready")
    seconds = time.perf_counter() - start
    error = page.evaluate("window.stafView.error")
    if error:
        raise SystemExit(f"the page failed: {error}")
    return page, seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--texels", type=int, default=400)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--work", "--out", type=Path, default=ROOT / "build" / "bench-web-view")
    parser.add_argument("--sheet", type=Path, help="write the page's contact sheet here")
    parser.add_argument("--no-storm", action="store_true", help="skip the Storm baseline")
    parser.add_argument("--smoke", action="store_true",
                        help="32x32 texels, 2 frames at 64x64 (seconds; the suite runs it)")
    args = parser.parse_args(argv)
    sizes, loads, load_size = (256, 512, 1024), 3, 512
    if args.smoke:
        args.texels, args.frames, sizes, loads, load_size = 32, 2, (64,), 1, 64
    args.work.mkdir(parents=True, exist_ok=True)
    from playwright.sync_api import sync_playwright

    layer, faster = _asset(args.work, args.texels)
    result = {"texels": args.texels, "asset": str(layer)}
    t0 = time.perf_counter()
    data = web_view.page_data(layer)
    result["server_prepare_s"] = round(time.perf_counter() - t0, 3)
    result["views"] = len(data.manifest["views"])
    result["bytes"] = {"textures": sum(len(v) for k, v in data.files.items()
                                       if k.startswith("data/textures")),
                       "shaders": sum(len(v["vertex"]) + len(v["pixel"])
                                      for v in data.manifest["views"].values())}
    t0 = time.perf_counter()
    for _ in range(3):
        web_view.texture_levels(layer.parent / "textures" / "Kd_A.exr")
    result["read_one_texture_s"] = round((time.perf_counter() - t0) / 3, 4)
    server = web_view.make_server(layer)
    web_view.serve_in_thread(server)
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium",
                                    args=list(web_view.CHROMIUM_ARGS))
        result["load"] = []
        for _ in range(loads):
            page, seconds = _page(browser, url + f"?width={load_size}&height={load_size}")
            steps = page.evaluate("window.stafView.loadSteps")
            result["load"].append({
                "navigation_s": round(seconds, 3),
                "page_load_ms": round(page.evaluate("window.stafView.loadMs"), 1),
                **{k: round(v, 1) for k, v in steps.items()}})
            page.close()
        frames = {}
        for size in sizes:
            page, _ = _page(browser, url + f"?width={size}&height={size}")
            for view in ("shaded", "Kd"):
                page.select_option("#view", view)
                page.fill("#time", "0.5")
                ms = page.evaluate(f"window.stafView.timing({args.frames})")
                frames[f"{view}@{size}"] = {"ms_per_frame": round(ms, 1),
                                            "fps": round(1000 / ms, 2)}
            page.close()
        result["frames"] = frames
        print(json.dumps(result, indent=1), flush=True)
        if args.sheet:
            _contact_sheet(browser, url, layer, faster, args)
        browser.close()
    server.shutdown()
    if not args.no_storm:
        from pipeline.render.shot import render

        t0 = time.perf_counter()
        report = render(layer, args.work / "storm", [0.45, 0.5, 0.55], renderer="storm",
                        resolution=(sizes[-1], sizes[-1]), layout="sphere", spp=1,
                        overwrite=True)
        per_frame = [f["seconds"] for f in report["frames"]]
        result[f"storm_{sizes[-1]}"] = {"seconds_per_frame": per_frame,
                                        "total_s": round(time.perf_counter() - t0, 2),
                                        "renderer": report["renderer"]}
        page_ms = frames[f"shaded@{sizes[-1]}"]["ms_per_frame"]
        result["storm_over_page"] = round(min(per_frame) * 1000 / page_ms, 2)
    (args.work / "bench_web_view.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: result[k] for k in (f"storm_{sizes[-1]}", "storm_over_page")
                      if k in result},
                     indent=1))
    return 0


def _contact_sheet(browser, url, layer, faster, args) -> None:
    """Screenshots of the whole page in eight states, as one image (the last: v002, which
    rusts 1.5 times as fast, beside v001)."""
    import numpy as np

    from pipeline.core.color import read_image
    from pipeline.render.shot import _contact_sheet as sheet

    other = web_view.make_server(faster, compare=layer)
    web_view.serve_in_thread(other)
    states = [("t = 0", url, {"time": "0"}), ("t = 0.5", url, {"time": "0.5"}),
              ("t = 1", url, {"time": "1"}), ("t = 1.25", url, {"time": "1.25"}),
              ("Kd at t = 0.5", url, {"time": "0.5", "view": "Kd"}),
              ("Kd effective time", url, {"time": "0.5", "view": "Kd.effective_time"}),
              ("preview mesh, environment", url, {"time": "0.8", "geometry": "preview",
                                                  "environment": True}),
              ("v002 (1.5x the rates) beside v001", f"http://127.0.0.1:{other.server_address[1]}/",
               {"time": "0.7", "azimuth": "60"})]
    images, labels = [], []
    for label, base, state in states:
        page, _ = _page(browser, base + "?width=384&height=384")
        for key, value in state.items():
            if key in ("view", "geometry"):
                page.select_option(f"#{key}", value)
            elif key == "environment":
                page.check("#environment")
            else:
                page.fill(f"#{key}", value)
        path = args.work / f"page_{len(images)}.png"
        page.screenshot(path=str(path))
        images.append(np.round(read_image(path, linearize=False)[..., :3] * 255).astype(np.uint8))
        labels.append(label)
        page.close()
    other.shutdown()
    args.sheet.parent.mkdir(parents=True, exist_ok=True)
    sheet(images, labels, args.sheet, columns=2)
    print(f"contact sheet: {args.sheet}")


if __name__ == "__main__":
    raise SystemExit(main())
