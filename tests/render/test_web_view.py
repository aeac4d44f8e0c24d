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
    # The GPU's own limits hold the asset whole: its published maps, level 0 first.
    assert [p["level"] for p in page.evaluate("window.stafView.textures")] == [0, 0]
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


def _gpu_bytes(info, levels) -> int:
    """What the page counts a texture's levels as on the GPU: RGB held as RGBA."""
    texel = (4 if info["channels"] == 3 else info["channels"]) * (2 if info["type"] == "half"
                                                                 else 4)
    return sum(w * h * texel for w, h, *_ in levels)


def _texture_bytes(manifest, level: int) -> int:
    """The bytes the page uploads with its maps from MIP ``level``: the maps' levels from
    there down, a labels map's one level, the N x 1 curves, the environment and OCIO's
    tables whole."""
    labels = {u["value"] for view in manifest["views"].values() for u in view["uniforms"]
              if u["type"] == "filename" and u["path"].endswith("/labels")}
    total = 0
    for key, info in manifest["textures"].items():
        (w, h, *_), curve = info["levels"][0], info["levels"][0][1] == 1
        total += _gpu_bytes(info, [(max(1, w >> level), max(1, h >> level))] if key in labels
                            else info["levels"] if curve else info["levels"][level:])
    whole = [*manifest["environment"].values(), *manifest["display"]["textures"]]
    return total + sum(_gpu_bytes(info, info["levels"]) for info in whole)


def _mib(count: int | float) -> str:
    """Bytes as the page writes MiB: whole from 100, one decimal from 1, else two digits."""
    m = count / 2**20
    if m >= 100:
        return f"{m:.0f}"
    return f"{m:.1f}" if m >= 1 else np.format_float_positional(float(f"{m:.2g}"), trim="-")


def _bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """GL's bilinear filter of ``image`` (``(h, w, c)``, clamped at the edges) at the
    normalized coordinates ``u`` (across) by ``v`` (down): ``(len(v), len(u), c)``."""
    h, w = image.shape[:2]

    def taps(x, n):
        p = np.clip(x * n - 0.5, 0, n - 1)
        i0 = np.minimum(np.floor(p).astype(int), n - 1)
        return i0, np.minimum(i0 + 1, n - 1), p - i0

    x0, x1, fx = taps(u, w)
    y0, y1, fy = taps(v, h)
    fx, fy = fx[None, :, None], fy[:, None, None]
    top = image[y0][:, x0] * (1 - fx) + image[y0][:, x1] * fx
    bottom = image[y1][:, x0] * (1 - fx) + image[y1][:, x1] * fx
    return top * (1 - fy) + bottom * fy


def _coarser_level_bound(levels) -> float:
    """The largest difference a map's view can show drawn from MIP level 1 instead of 0.

    GL's trilinear filter blends the bilinear images B_l, B_l+1 of two neighbouring
    levels; with level 1 as the first, a pixel that blended B_0 and B_1 gets B_1 and
    one at lod >= 1 the very same blend, so a pixel changes by at most max |B_0 - B_1|.
    B_0 - B_1 is bilinear between the texel centres of both levels, so its largest
    value is at those centres (and the edges): evaluated there, exactly."""
    fine, coarse = levels[0], levels[1]

    def knots(n0, n1):
        return np.unique(np.concatenate([(np.arange(n0) + 0.5) / n0,
                                         (np.arange(n1) + 0.5) / n1, [0.0, 1.0]]))

    u = knots(fine.shape[1], coarse.shape[1])
    v = knots(fine.shape[0], coarse.shape[0])
    return float(np.abs(_bilinear(fine, u, v) - _bilinear(coarse, u, v)).max())


def test_the_page_holds_the_finest_mip_level_that_fits(published, browser, server):
    """Must show: the page's maps start at the finest MIP level within MAX_TEXTURE_SIZE
    and the texture budget, and the page says which and why. With the GPU's own limits
    (or a ?max-texture-size above them: it never raises) level 0, pixel for pixel the
    image the other tests compare with Storm and Mitsuba; ?texture-memory-mib below
    level 0's bytes gives level 1 (16x12 of 32x24), a render within the bound of the two
    levels' bilinear images; limits nothing fits are an error in the page."""
    from pipeline.render.web_view import texture_levels

    def read(page):
        return np.array(page.evaluate("Array.from(window.stafView.renderers[0].readLinear())"),
                        np.float32).reshape(-1, 4)

    def draw(page, view):
        page.select_option("#view", view)
        page.fill("#time", "0.6")
        return read(page)

    page, errors = _open(browser, server, width=64, height=64)
    gpu = page.evaluate("window.stafView.renderers[0].gl.getParameter("
                        "window.stafView.renderers[0].gl.MAX_TEXTURE_SIZE)")
    manifest = page.evaluate("window.stafView.manifest")
    plans = page.evaluate("window.stafView.textures")
    full = _texture_bytes(manifest, 0)
    assert len(plans) == 2  # the compared version chooses too
    for plan in plans:
        assert (plan["level"], plan["width"], plan["height"]) == (0, 32, 24), plan
        assert plan["limitedBy"] is None and plan["bytes"] == full
        assert plan["maxTextureSize"] == gpu and plan["budgetBytes"] == 1536 * 2**20 / 2
        text = (f"full resolution 32x24 (fits: GPU MAX_TEXTURE_SIZE {gpu}, "
                f"{_mib(full)} MiB of 768 MiB (1536 MiB for 2 versions))")
        assert plan["text"] == text
    # The same for both versions: said once.
    assert page.inner_text("#status").endswith(f"; textures: {text}")
    print(page.inner_text("#status"))
    shaded, factor = draw(page, "shaded"), draw(page, "Kd.A")
    page.close()
    # Limits at or above what the page holds: the same level, the same pixels.
    for limit, held in ((gpu * 4, gpu), (1024, 1024)):  # 1024: the curves' width
        page, more = _open(browser, server, width=64, height=64, **{"max-texture-size": limit})
        errors += more
        plan = page.evaluate("window.stafView.textures[0]")
        assert plan["level"] == 0 and plan["maxTextureSize"] == held
        np.testing.assert_array_equal(draw(page, "shaded"), shaded)
        np.testing.assert_array_equal(draw(page, "Kd.A"), factor)
        page.close()
    # A budget between level 1's bytes and level 0's (two versions: twice that).
    half = _texture_bytes(manifest, 1)
    assert half < full
    budget = (half + full) / 2**20
    page, more = _open(browser, server, width=64, height=64, **{"texture-memory-mib": budget})
    errors += more
    plan = page.evaluate("window.stafView.textures[0]")
    assert (plan["level"], plan["width"], plan["height"], plan["fullWidth"],
            plan["fullHeight"]) == (1, 16, 12, 32, 24)
    assert plan["limitedBy"] == "memory" and plan["bytes"] == half
    assert plan["text"] == (
        f"MIP level 1 (16x12) of 32x24: level 0 would take {_mib(full)} MiB, over "
        f"the texture budget of {_mib(budget * 2**19)} MiB ({_mib(budget * 2**20)} MiB for "
        f"2 versions; ?texture-memory-mib); this level takes {_mib(half)} MiB")
    print(page.inner_text("#status"))
    assert plan["text"] in page.inner_text("#status")
    levels = [np.frombuffer(raw, np.float16).reshape(h, w, 3).astype(np.float64)
              for w, h, raw in texture_levels(published[0].parent / "textures"
                                              / "Kd_A.exr")["levels"][:2]]
    bound = _coarser_level_bound(levels)
    coarse_factor, coarse_shaded = draw(page, "Kd.A"), draw(page, "shaded")
    covered = factor[:, 3] > 0
    assert covered.sum() > 1000 and np.array_equal(coarse_factor[:, 3] > 0, covered)
    change = np.abs(coarse_factor[covered, :3] - factor[covered, :3])
    # The filter's own rounding (8-bit weights are allowed): 2^-8 of the map's range.
    slack = 2.0**-8 * float(levels[0].max() - levels[0].min())
    print("Kd.A", change.max(), change.mean(), "bound", bound, "slack", slack)
    assert change.max() <= bound + slack
    assert change.max() > 0  # level 1 drawn, not level 0 again
    # Shaded, through phi and the lobe: close on average, not bounded pixel by pixel.
    change = np.abs(coarse_shaded[covered, :3] - shaded[covered, :3]).mean()
    print("shaded", change, shaded[covered, :3].mean())
    assert 0 < change < 0.05 * shaded[covered, :3].mean()
    assert page.evaluate("window.stafView.error") is None
    page.close()
    # Nothing fits: the budget below what the coarsest level takes, the curves (1024 x 1,
    # read at level 0 only) wider than MAX_TEXTURE_SIZE, a limit that is no number.
    for query, message in (
            ({"texture-memory-mib": 0.0001}, "rust v001: no MIP level of its textures fits: "
             "even the coarsest, with the curves and the environment whole, takes 0.39 MiB, "
             "over the texture budget of 0.00005 MiB (0.0001 MiB for 2 versions; "
             "?texture-memory-mib)"),
            ({"max-texture-size": 512}, "textures/Kd_phi.exr: 1024x1 texels, more than "
             f"MAX_TEXTURE_SIZE 512 (?max-texture-size; the GPU's {gpu}); it is not a map "
             "the page can draw from a coarser MIP level"),
            ({"max-texture-size": "abc"}, "?max-texture-size=abc: not a positive number")):
        page, more = _open(browser, server, **query)
        errors += more
        print(page.inner_text("#error"))
        assert page.inner_text("#error") == message
        assert page.evaluate("window.stafView.error") == message
        assert page.inner_text("#status") == "error"
        page.close()
    assert not errors


def test_a_coarser_level_is_the_stored_one_and_labels_keep_their_sets(browser, tmp_path):
    """From MIP level 1, a map's first level on the GPU is the stored level 1, bit for bit,
    and a curve-set labels map (two sets: an apple's core) is level 0's nearest texels,
    every one a set's label, not the stored level's averages of neighbouring labels."""
    from pipeline.core.synthetic import two_process_truth
    from pipeline.publish.asset import publish
    from pipeline.render.web_view import make_server, serve_in_thread, texture_levels

    two_process_truth((24, 32), seed=3).write(tmp_path / "model")
    layer = publish(tmp_path / "model", "apple", tmp_path / "assets")
    srv = make_server(layer)
    serve_in_thread(srv)
    url = f"http://127.0.0.1:{srv.server_address[1]}/"
    try:
        page, errors = _open(browser, url, width=16, height=16, view="Kd")
        full = _texture_bytes(page.evaluate("window.stafView.manifest"), 0)
        assert page.evaluate("window.stafView.textures[0].bytes") == full
        page.close()
        page, more = _open(browser, url, width=16, height=16, view="Kd",
                           **{"texture-memory-mib": (full - 1) / 2**20})
        errors += more
        plan = page.evaluate("window.stafView.textures[0]")
        assert (plan["level"], plan["roles"]["textures/curve_labels.exr"]) == (1, "labels")

        def held(key, w, h):  # the texture's level 0 on the GPU, rows as uploaded
            return np.array(page.evaluate("""([key, w, h]) => {
              const r = window.stafView.renderers[0];
              const gl = r.gl;
              const fb = gl.createFramebuffer();
              gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
              gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D,
                r.textures[key], 0);
              const out = new Float32Array(w * h * 4);
              gl.readPixels(0, 0, w, h, gl.RGBA, gl.FLOAT, out);
              gl.bindFramebuffer(gl.FRAMEBUFFER, null);
              gl.deleteFramebuffer(fb);
              return Array.from(out);
            }""", [key, w, h]), np.float32).reshape(h, w, 4)[..., 0]

        def stored(name):
            return [np.frombuffer(raw, np.float16 if len(raw) == 2 * w * h else np.float32)
                    .reshape(h, w) for w, h, raw in texture_levels(layer.parent / "textures"
                                                                   / name)["levels"]]

        ks = stored("Ks_A.exr")  # one channel: a float render target (RGB is none)
        np.testing.assert_array_equal(held("textures/Ks_A.exr", 16, 12), ks[1])
        labels = stored("curve_labels.exr")
        assert set(np.unique(labels[0])) == {0, 1}
        assert not set(np.unique(labels[1])) <= {0, 1}  # the stored level averages them
        page_labels = held("textures/curve_labels.exr", 16, 12)
        np.testing.assert_array_equal(page_labels, labels[0][1::2, 1::2])
        assert page.evaluate("window.stafView.error") is None and not errors
        page.close()
    finally:
        srv.shutdown()
        srv.server_close()


def test_the_level_choice_at_studio_size(browser, server):
    """The page's choice for a studio asset (12 factor maps of 4096^2 half floats with
    their MIP chains, three 1024 x 1 float curves), by its own function: whole within the
    default 1536 MiB (1024.04 MiB: RGB counts as RGBA); level 1 (2048^2) under a
    MAX_TEXTURE_SIZE of 2048, under a 1024 MiB budget, beside a second version, and as
    float maps; a MAX_TEXTURE_SIZE under the curves' 1024 is an error."""
    page, errors = _open(browser, server, width=16, height=16)
    size, chain = 4096, []
    while True:
        chain.append([size, size, 0, 0])
        if size == 1:
            break
        size //= 2
    curve = [[1024 >> k, 1, 0, 0] for k in range(11)]
    views = {"shaded": {"uniforms": []}}
    textures = {}
    for group, channels in (("Kd", 3), ("Ks", 1), ("sigma", 1)):
        for factor in ("A", "D", "R", "O", "phi"):
            key = f"textures/{group}_{factor}.exr"
            textures[key] = {"channels": channels, "type": "float" if factor == "phi"
                             else "half", "levels": curve if factor == "phi" else chain}
            views["shaded"]["uniforms"].append({"name": key, "type": "filename", "value": key,
                                                "path": f"{group}_staf/{factor}"})
    manifest = {"asset": "studio", "asset_version": "v001", "textures": textures,
                "views": views, "environment": {}, "display": None}
    maps = sum(_gpu_bytes(t, t["levels"]) for k, t in textures.items() if "phi" not in k)
    curves = sum(_gpu_bytes(t, t["levels"]) for k, t in textures.items() if "phi" in k)

    def plan(gpu=16384, mib=1536, shared=1, limit=None, kind="half"):
        for key, info in textures.items():
            if "phi" not in key:
                info["type"] = kind
        return page.evaluate(
            "([m, l]) => { const {roles, ...p} = window.stafView.planTextures(m, l); "
            "return p; }",
            [manifest, {"maxTextureSize": limit or gpu, "gpuMaxTextureSize": gpu,
                        "budgetMiB": mib, "budgetBytes": mib * 2**20 / shared,
                        "shared": shared}])

    whole = plan()
    assert whole["level"] == 0 and whole["bytes"] == maps + curves
    assert 2**30 < whole["bytes"] < 1.001 * 2**30
    assert whole["text"] == ("full resolution 4096x4096 (fits: GPU MAX_TEXTURE_SIZE 16384, "
                             "1024 MiB of 1536 MiB)")
    small = plan(limit=2048)
    assert (small["level"], small["width"], small["limitedBy"]) == (1, 2048, "MAX_TEXTURE_SIZE")
    assert small["text"] == ("MIP level 1 (2048x2048) of 4096x4096: MAX_TEXTURE_SIZE 2048 "
                             "(?max-texture-size; the GPU's 16384); this level takes 256 MiB")
    assert plan(gpu=2048)["text"].startswith("MIP level 1 (2048x2048) of 4096x4096: GPU "
                                             "MAX_TEXTURE_SIZE 2048;")
    lean = plan(mib=1024)
    assert (lean["level"], lean["limitedBy"]) == (1, "memory")
    assert lean["text"] == ("MIP level 1 (2048x2048) of 4096x4096: level 0 would take 1024 "
                            "MiB, over the texture budget of 1024 MiB (?texture-memory-mib); "
                            "this level takes 256 MiB")
    assert plan(shared=2)["level"] == 1
    assert plan(kind="float")["level"] == 1
    assert plan(mib=4096, kind="float")["level"] == 0
    message = page.evaluate(
        "(m) => { try { window.stafView.planTextures(m, {maxTextureSize: 512, "
        "gpuMaxTextureSize: 16384, budgetMiB: 1536, budgetBytes: 2 ** 30, shared: 1}); } "
        "catch (exc) { return exc.message; } }", manifest)
    assert message.startswith("textures/Kd_phi.exr: 1024x1 texels, more than MAX_TEXTURE_SIZE "
                              "512 (?max-texture-size; the GPU's 16384)")
    assert not errors
    page.close()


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
