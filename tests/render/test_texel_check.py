"""Issue 16, the way a renderer sees it: a fitted asset on a board at 4 pixels per texel,
rendered by Mitsuba (bilinear factor maps, the exact BSDF), against its texels' own
radiances at t = 0, 0.5, 1, 1.25."""

import mitsuba  # noqa: F401  (required: a missing one is a failure)
import numpy as np
import pytest

from pipeline.core.synthetic import synthesize
from pipeline.fit import FitOptions, fit_staf
from pipeline.render.texel_check import (
    check_filtering,
    interpolated_radiance,
    outside_texel_range,
    texel_radiance,
)

TIMES = (0.0, 0.5, 1.0, 1.25)


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    """A 24x24 rusting sample (30 frames, 1% noise, the seed whose pixel-by-pixel fit
    blotches) fitted pixel by pixel and with the coherence step, each published."""
    from pipeline.publish.asset import publish

    root = tmp_path_factory.mktemp("texel-check")
    sample = synthesize("rusting", (24, 24), 30, noise=0.01, seed=0)
    out = {}
    for name, coherence in (("alone", 0), ("coherent", FitOptions().coherence)):
        model, _ = fit_staf(sample.tsv, FitOptions(coherence=coherence))
        model.write(root / name)
        out[name] = publish(root / name, name, root / "published"), model
    return root, out


def test_coherent_fit_filters_in_mitsuba_and_the_per_pixel_fit_does_not(assets):
    root, out = assets
    rows = {name: check_filtering(layer, root / f"check-{name}", TIMES)
            for name, (layer, _) in out.items()}
    for name, result in rows.items():
        print(name, [(r["time"], round(r["outside"], 4), r["negative"], r["black"])
                     for r in result])
    for r in rows["coherent"]:
        assert r["outside"] <= 0.01 and r["negative"] == 0 and r["black"] == 0, r
    assert max(r["outside"] for r in rows["alone"]) > 0.03


def test_the_numpy_check_sees_what_mitsuba_renders(assets):
    """What the fit tests measure in numpy (bilinear factors, the model, the BRDF) is
    Mitsuba's image to within its sampling of each pixel's footprint (4 spp: 2%), so the
    two give the same share outside."""
    from pipeline.core.exr import read_exr_channels

    root, out = assets
    layer, model = out["alone"]
    result = check_filtering(layer, root / "numpy-vs-mitsuba", TIMES)
    for t, row in zip(TIMES, result, strict=True):
        frame = sorted((root / "numpy-vs-mitsuba" / "frames").glob("*.exr"))[TIMES.index(t)]
        image = read_exr_channels(frame, tuple("RGB")).astype(np.float64)
        mine = interpolated_radiance(model, t, 4)
        assert np.median(np.abs(image - mine) / np.maximum(mine, 1e-3)) < 0.02, t
        ours = outside_texel_range(mine, texel_radiance(model, t), 4)["outside"]
        assert abs(ours - row["outside"]) < 0.02, (t, ours, row["outside"])
