"""Open an exported lookdev page (``staf view ASSET --export DIR``) in headless Chromium.

Usage (a process of its own, so that ``_process.measure`` can time it)::

    python benchmarks/_page_load.py PAGE_DIR SCREENSHOT.png [--size 512]

Serves ``PAGE_DIR`` with Python's static file server on a free loopback port, opens it
in Debian's Chromium through Playwright (WebGL2 on SwiftShader, the arguments
``pipeline.render.web_view.CHROMIUM_ARGS``, as ``tests/render/test_web_view.py``),
waits for ``window.stafView.ready`` (the fetches, texture uploads, the first program's
compile and link, the first frame) and saves the canvas as ``SCREENSHOT.png``. Prints
one JSON line: ``load_s`` (navigation to ready) and ``error`` (the page's, or null);
exits 1 when the page reports an error.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import json
import shutil
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.render.web_view import CHROMIUM_ARGS  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("page", type=Path)
    parser.add_argument("screenshot", type=Path)
    parser.add_argument("--size", type=int, default=512, help="canvas pixels a side")
    args = parser.parse_args(argv)
    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    if not Path(chromium).exists():
        print(json.dumps({"load_s": None, "error": "chromium is not installed"}))
        print("chromium is not installed", file=sys.stderr)
        return 1
    from playwright.sync_api import sync_playwright

    handler = functools.partial(http.server.SimpleHTTPRequestHandler,
                                directory=str(args.page))
    handler.log_message = lambda *a, **k: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = (f"http://127.0.0.1:{server.server_address[1]}/"
           f"?width={args.size}&height={args.size}")
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=list(CHROMIUM_ARGS))
            page = browser.new_page(viewport={"width": args.size + 700,
                                              "height": args.size + 200})
            errors = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            start = time.perf_counter()
            page.goto(url)
            page.evaluate("window.stafView.ready")
            seconds = time.perf_counter() - start
            error = page.evaluate("window.stafView.error") or (errors[0] if errors else None)
            if not error:
                page.locator("#canvas").screenshot(path=str(args.screenshot))
            browser.close()
    finally:
        server.shutdown()
        server.server_close()
    print(json.dumps({"load_s": round(seconds, 3), "error": error}))
    if error:
        print(f"the lookdev page failed: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
