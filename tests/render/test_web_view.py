"""Lookdev in the browser (issue 22): `staf view` serves a page that runs the asset's own
MaterialX network as ESSL in WebGL2; driven here in headless Chromium (Debian's, through
Playwright) and compared with Storm and Mitsuba renders of the same view."""

import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.synthetic import make_truth

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
RES = 128
TIMES = (0.0, 0.5, 1.0, 1.25)


@pytest.fixture(scope="module")
def published(tmp_path_factory):
    """A rusting asset (textured, non-monotonic phi) in two versions: v001, and v002 with
    half its diffuse albedo (Kd's A and D halved)."""
    from pipeline.core.staf import StafModel
    from pipeline.publish.asset import publish

    root = tmp_path_factory.mktemp("web")
    model = make_truth("rusting", (24, 32), seed=3)
    model.write(root / "model")
    first = publish(root / "model", "rust", root / "assets")
    darker = StafModel.read(root / "model")
    darker.A[..., :3] *= 0.5
    darker.D[..., :3] *= 0.5
    darker.write(root / "darker")
    second = publish(root / "darker", "rust", root / "assets")
    return first, second


def _browser():
    if not Path(CHROMIUM).exists():
        pytest.fail("Debian's chromium is not installed (make's set-up installs it as root)")
    from playwright.sync_api import sync_playwright

    from pipeline.render.web_view import CHROMIUM_ARGS

    manager = sync_playwright().start()
    browser = manager.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
    return manager, browser


@pytest.fixture(scope="module")
def browser():
    manager, browser = _browser()
    yield browser
    browser.close()
    manager.stop()


@pytest.fixture(scope="module")
def server(published):
    from pipeline.render.web_view import make_server, serve_in_thread

    srv = make_server(published[0], compare=published[1])
    serve_in_thread(srv)
    yield f"http://127.0.0.1:{srv.server_address[1]}/"
    srv.shutdown()
    srv.server_close()


def _open(browser, url, **query):
    page = browser.new_page()
    errors = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(url + ("?" + "&".join(f"{k}={v}" for k, v in query.items()) if query else ""))
    page.evaluate("window.stafView.ready")
    return page, errors


def _linear_screenshot(page, exposure: float, path: Path) -> np.ndarray:
    """The canvas as a PNG screenshot, decoded to linear through OpenColorIO (an 8-bit
    PNG is sRGB) and the exposure divided out: ``(H, W, 3)``."""
    from pipeline.core.color import read_image

    page.locator("#canvas").screenshot(path=str(path))
    return read_image(path)[..., :3] / 2.0**exposure


def test_every_view_is_the_assets_network_and_compiles_as_essl(published):
    """The page's shaders are MaterialX's ESSL of the asset's own USD network: the same
    nodes and values as the publisher's document; each compiles as GLSL ES 3.00
    (glslangValidator); the time is one uniform; no varying keeps its attribute's name."""
    from pxr import UsdShade

    from pipeline.core.shading.usd_material import open_asset, select_network
    from pipeline.render.web_view import network_document, page_data

    layer = published[0]
    _layer, stage, prim = open_asset(layer)  # the stage kept: the material's prims live in it
    # The page is the project's own lookdev: the library network, the exact lobe (the
    # asset's default, the portable network, is what other renderers get).
    _doc, surface, _time = network_document(UsdShade.Material(prim))
    assert surface.getCategory() == "surface"
    select_network(stage, "library")
    _doc, surface, _time = network_document(UsdShade.Material(prim))
    assert surface.getCategory() == "staf_surface"
    kd = surface.getInput("Kd").getConnectedNode()
    assert kd.getCategory() == "staf_image"
    assert Path(kd.getInputValue("A")) == layer.parent / "textures" / "Kd_A.exr"
    assert kd.getInput("A").getColorSpace() == "lin_rec709"
    data = page_data(layer)
    views = data.manifest["views"]
    assert {"shaded", "Kd", "Ks", "sigma", "Kd.A", "sigma.O", "Ks.effective_time"} <= set(views)
    if not shutil.which("glslangValidator"):
        pytest.fail("glslangValidator is not installed (make's set-up installs it as root)")
    for name, view in views.items():
        assert view["time"] == ("scaled_time_in1" if not name.endswith(FACTOR_SUFFIXES)
                                else None), name
        for stage, source in (("vert", view["vertex"]), ("frag", view["pixel"])):
            assert source.startswith("#version 300 es")
            done = subprocess.run(["glslangValidator", "--stdin", "-S", stage],
                                  input=source, capture_output=True, text=True)
            assert done.returncode == 0, (name, stage, done.stdout[-600:])
        assert "out float i_geomprop" not in view["vertex"]
    # Textures go as stored: every MIP level's half floats, bit for bit.
    import OpenImageIO as oiio

    entry = data.manifest["textures"]["textures/Kd_A.exr"]
    blob = data.files["data/textures/Kd_A.exr.bin"]
    image = oiio.ImageInput.open(str(layer.parent / "textures" / "Kd_A.exr"))
    for level, (w, h, offset, length) in enumerate(entry["levels"]):
        assert image.seek_subimage(0, level)
        stored = image.read_image(0, level, 0, 3, oiio.HALF)
        assert stored.shape == (h, w, 3) and length == stored.nbytes
        assert np.frombuffer(blob, np.float16, length // 2, offset).reshape(h, w, 3).tobytes() \
            == stored.tobytes()
    image.close()
    assert len(entry["levels"]) > 1  # the published MIP chain, not one level


FACTOR_SUFFIXES = (".A", ".D", ".R", ".O")


@pytest.fixture(scope="module")
def references(published, tmp_path_factory):
    """Storm and Mitsuba renders of the lookdev sphere at the four times."""
    from pipeline.render.crosscheck import crosscheck

    out = tmp_path_factory.mktemp("crosscheck")
    report = crosscheck(published[0], out, TIMES, resolution=(RES, RES), spp=64,
                        renderers=("mitsuba", "storm"))
    return out, report


def test_the_page_matches_storm_and_mitsuba_as_its_slider_moves(browser, server, references,
                                                                 tmp_path):
    """Must show: the slider at t = 0, 0.5, 1 and 1.25; the canvas's screenshot within 3%
    of Storm's and Mitsuba's renders of the same view, on average over the lit sphere:
    as linear radiance (the page's plain sRGB display, decoded), and through the OCIO
    display/view against the renderers' own PNGs (``staf render``'s, the same view)."""
    from pipeline.core.color import read_image
    from pipeline.render.crosscheck import _interior, _read_rgba, compare
    from pipeline.render.shot import rendered_frames

    out, _report = references
    page, errors = _open(browser, server, width=RES, height=RES, display="srgb")
    reference = {name: [_read_rgba(f) for f in rendered_frames(out / name)]
                 for name in ("mitsuba", "storm")}
    peak = max(float(m[..., :3].max()) for m in reference["mitsuba"])
    exposure = np.floor(-np.log2(peak) * 10) / 10  # the brightest pixel just below white
    page.fill("#exposure", f"{exposure:.1f}")
    rows = []
    for i, t in enumerate(TIMES):
        page.fill("#time", str(t))
        assert page.evaluate("window.stafView.state.time") == t
        shot = _linear_screenshot(page, exposure, tmp_path / f"page_{i}.png")
        m = reference["mitsuba"][i]
        lum = m[..., :3].mean(-1)
        interior = _interior(m[..., 3])
        lit = interior & (lum > 0.02 * lum[interior].max())
        row = {name: compare(shot, reference[name][i][..., :3], lit)
               for name in ("mitsuba", "storm")}
        rows.append(row)
        print(t, row)
        for name in ("mitsuba", "storm"):
            assert row[name]["mean"] < 0.03, (t, name, row[name])
    # Through OCIO: the page's default display, at the renders' exposure.
    page.select_option("#display", "ocio")
    page.fill("#exposure", "0")
    for i, t in enumerate(TIMES):
        page.fill("#time", str(t))
        path = tmp_path / f"page_ocio_{i}.png"
        page.locator("#canvas").screenshot(path=str(path))
        shot = read_image(path, linearize=False)[..., :3]
        m = reference["mitsuba"][i]
        lum = m[..., :3].mean(-1)
        interior = _interior(m[..., 3])
        lit = interior & (lum > 0.02 * lum[interior].max())
        row = {f"{name}_ocio": compare(shot, read_image(rendered_frames(out / name, "png")[i],
                                                        linearize=False)[..., :3], lit)
               for name in ("mitsuba", "storm")}
        rows[i].update(row)
        print(t, row)
        for name, r in row.items():
            assert r["mean"] < 0.03, (t, name, r)
    assert not errors and page.evaluate("window.stafView.error") is None
    page.close()
    (tmp_path / "rows.json").write_text(json.dumps(rows))


def test_time_scale_and_offset_act_as_the_shot_primvars(browser, server):
    """t' = scale t + offset per instance: scale 2 at t = 0.25 is t = 0.5, offset 0.25 at
    t = 0.25 is t = 0.5, pixel for pixel (the same shader, the same effective time)."""
    page, errors = _open(browser, server, width=64, height=64)

    def pixels():
        return np.array(page.evaluate(
            "Array.from(window.stafView.renderers[0].readLinear())"), np.float32)

    page.fill("#time", "0.5")
    target = pixels()
    page.fill("#time", "0.25")
    quarter = pixels()
    page.fill("#time-scale", "2")
    scaled = pixels()
    page.fill("#time-scale", "1")
    page.fill("#time-offset", "0.25")
    shifted = pixels()
    assert np.abs(quarter - target).max() > 1e-3  # the material does change over time
    np.testing.assert_array_equal(scaled, target)
    np.testing.assert_allclose(shifted, target, atol=1e-6)
    assert not errors
    page.close()


def test_views_versions_and_controls(browser, server):
    """Every view draws without an error; the second version's canvas draws its own data
    (half the first's Kd, to the published textures' half-float rounding: 2^-11 of A and
    of D each, in both versions); the light and the environment act."""
    page, errors = _open(browser, server, width=64, height=64)
    for name in json.loads(page.evaluate("JSON.stringify(Object.keys("
                                         "window.stafView.manifest.views))")):
        page.select_option("#view", name)
        for geometry in ("sphere", "plane", "preview"):
            page.select_option("#geometry", geometry)
    assert page.evaluate("window.stafView.error") is None and not errors

    def read(k=0):
        return np.array(page.evaluate(
            f"Array.from(window.stafView.renderers[{k}].readLinear())"), np.float32)

    page.select_option("#view", "Kd")
    page.select_option("#geometry", "sphere")
    page.fill("#time", "0.6")
    first, second = read(0).reshape(-1, 4), read(1).reshape(-1, 4)
    covered = first[:, 3] > 0
    assert covered.sum() > 1000
    kd, half = first[covered, :3], second[covered, :3]
    assert np.abs(half - 0.5 * kd).max() <= 4 * 2.0**-11 * kd.max()
    assert np.abs(half - kd).max() > 0.05  # not the first version drawn twice
    # The asset's preview card lies flat (+y up): the camera looks at it from above.
    page.select_option("#geometry", "preview")
    card = read().reshape(-1, 4)
    assert (card[:, 3] > 0).sum() > 0.2 * len(card)
    box = page.locator("#canvas").bounding_box()
    page.mouse.move(box["x"] + 20, box["y"] + 30)
    page.mouse.down()
    page.mouse.move(box["x"] + 40, box["y"] + 10)
    page.mouse.up()
    assert page.evaluate("window.stafView.state.orbit") == [-8, 52]  # 0.4 degrees a pixel
    page.select_option("#geometry", "sphere")
    assert page.evaluate("window.stafView.state.orbit") == [0, 0]
    page.select_option("#view", "shaded")
    before = read()
    page.fill("#azimuth", "90")
    assert np.abs(read() - before).max() > 0.01
    page.fill("#intensity", "0")
    rgb = read().reshape(-1, 4)[:, :3]
    assert np.abs(rgb).max() == 0  # no light, no environment: black
    page.check("#environment")
    assert read().reshape(-1, 4)[:, :3].max() > 0.01  # the sky lights it
    page.close()


def test_exported_page_is_the_served_page(published, browser, tmp_path):
    """`staf view --export DIR` writes static files that any web server serves: the same
    pixels as the live server's."""
    import functools
    import http.server
    import threading

    from pipeline.render.web_view import export, make_server, serve_in_thread

    out = export(published[0], tmp_path / "page")
    assert (out / "index.html").is_file() and (out / "data" / "asset.json").is_file()
    with pytest.raises(InputError, match="already exists"):
        export(published[0], out)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(out))
    static = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=static.serve_forever, daemon=True).start()
    live = make_server(published[0])
    serve_in_thread(live)
    try:
        images = []
        for srv in (static, live):
            page, errors = _open(browser, f"http://127.0.0.1:{srv.server_address[1]}/",
                                 width=48, height=48)
            page.fill("#time", "0.7")
            images.append(page.evaluate("Array.from(window.stafView.renderers[0]"
                                        ".readLinear())"))
            assert not errors
            page.close()
        assert images[0] == images[1]
    finally:
        for srv in (static, live):
            srv.shutdown()
            srv.server_close()


def test_errors_a_user_can_hit(published, browser, tmp_path):
    """A missing texture, an asset without the API, a package and a port in use are
    one-line errors on the command line; a file missing from an exported page and WebGL2
    missing are said in the page."""
    from pipeline.render.web_view import make_server

    broken = tmp_path / "broken"
    shutil.copytree(published[0].parent, broken)
    (broken / "textures" / "Ks_R.exr").unlink()
    with pytest.raises(InputError, match=r"Ks_R\.exr: missing texture"):
        make_server(broken)
    plain = tmp_path / "plain.usda"
    plain.write_text("#usda 1.0\ndef Xform \"x\" {}\n")
    with pytest.raises(InputError, match="no material with StafTimeVaryingMaterialAPI"):
        make_server(plain)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(InputError, match=f"port {port} on 127.0.0.1: .*--port"):
            make_server(published[0], port=port)
        done = subprocess.run([sys.executable, "-m", "pipeline", "view", str(published[0]),
                               "--port", str(port)], capture_output=True, text=True,
                              timeout=120)
        assert done.returncode != 0
        assert done.stderr.strip().count("\n") == 0 and f"port {port}" in done.stderr
    with pytest.raises(InputError, match=r"\.usdz: staf view reads a version folder"):
        make_server(tmp_path / "rust_v001.usdz")
    # A file the exported page names is gone: the page says which.
    from pipeline.render.web_view import export

    out = export(published[0], tmp_path / "page")
    (out / "data" / "textures" / "Ks_O.exr.bin").unlink()
    import functools
    import http.server
    import threading

    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(out))
    static = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=static.serve_forever, daemon=True).start()
    try:
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{static.server_address[1]}/")
        page.evaluate("window.stafView.ready")
        assert "data/textures/Ks_O.exr.bin: 404" in page.inner_text("#error")
        page.close()
    finally:
        static.shutdown()
        static.server_close()
    # WebGL2 unavailable: a browser without 3D APIs.
    from pipeline.render.web_view import CHROMIUM_ARGS, serve_in_thread

    srv = make_server(published[0])
    serve_in_thread(srv)
    no_gl = browser.browser_type.launch(executable_path=CHROMIUM,
                                        args=[*CHROMIUM_ARGS, "--disable-3d-apis"])
    try:
        page = no_gl.new_page()
        page.goto(f"http://127.0.0.1:{srv.server_address[1]}/")
        page.evaluate("window.stafView.ready")
        assert "WebGL2 is not available" in page.inner_text("#error")
    finally:
        no_gl.close()
        srv.shutdown()
        srv.server_close()


def test_the_lookdev_server_answers_only_for_itself_and_bounds_its_connections(published,
                                                                            capsys):
    """A DNS-rebinding page (another site's name in ``Host``) gets 421, not the asset;
    HEAD is answered; 100 half-open connections hold at most MAX_CONNECTIONS threads and
    time out; a client that goes away is one line, not a traceback. Before: any Host was
    served, 400 half-open connections kept 400 threads, HEAD got 501, and each
    disconnect printed a BrokenPipe traceback."""
    import http.client
    import threading
    import time

    from pipeline.render import web_view
    from pipeline.render.web_view import MAX_CONNECTIONS, host_allowed, make_server

    for header, bound, allowed in (("127.0.0.1:8022", "127.0.0.1", True),
                                   ("localhost:8022", "127.0.0.1", True),
                                   ("[::1]:8022", "127.0.0.1", True),
                                   ("attacker.example:8022", "127.0.0.1", False),
                                   ("10.1.2.3:8022", "127.0.0.1", False),
                                   ("10.1.2.3:8022", "0.0.0.0", True),
                                   ("attacker.example", "0.0.0.0", False),
                                   (None, "127.0.0.1", False)):
        assert host_allowed(header, bound) is allowed, (header, bound)
    srv = make_server(published[0])
    srv.RequestHandlerClass.timeout = 1.0  # the same code path, sooner
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    port = srv.server_address[1]

    def ask(method, host):
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        c.request(method, "/data/asset.json", headers={"Host": host})
        r = c.getresponse()
        body = r.read()
        c.close()
        return r.status, r.getheader("Content-Length"), body

    try:
        status, length, body = ask("GET", f"127.0.0.1:{port}")
        assert status == 200 and int(length) == len(body) > 0
        assert ask("HEAD", f"localhost:{port}") == (200, length, b"")
        status, _, body = ask("GET", f"attacker.example:{port}")
        assert status == 421 and b"answers requests for 127.0.0.1 only" in body
        before = threading.active_count()
        silent = [socket.create_connection(("127.0.0.1", port)) for _ in range(100)]
        time.sleep(0.3)
        assert threading.active_count() - before <= MAX_CONNECTIONS
        time.sleep(1.5)  # past the connection timeout: their threads are gone
        assert threading.active_count() - before <= 2
        for s in silent:
            s.close()
        assert ask("GET", f"127.0.0.1:{port}")[0] == 200
        capsys.readouterr()
        try:
            raise BrokenPipeError(32, "Broken pipe")
        except BrokenPipeError:
            srv.handle_error(None, ("192.0.2.7", 50000))
        err = capsys.readouterr().err.strip().splitlines()
        assert err == ["staf view: 192.0.2.7: BrokenPipeError (the client went away)"]
    finally:
        srv.shutdown()
        srv.server_close()
    assert web_view.CONNECTION_TIMEOUT_S == 10.0


def test_staf_view_warns_when_it_serves_beyond_this_machine(published):
    proc = subprocess.Popen([sys.executable, "-m", "pipeline", "view", str(published[0]),
                             "--host", "0.0.0.0", "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "staf view:" in line and ":0" not in line.split("at ")[-1]
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    assert "staf: warning: serving on 0.0.0.0, beyond this machine" in err
