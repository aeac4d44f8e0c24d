"""Image quilting's window matching (pipeline/edit/quilting.py) against its definition."""

import numpy as np
import pytest

from pipeline.edit.quilting import _Windows, quilt


@pytest.mark.parametrize("shape", [(23, 29, 3), (16, 16, 10)])
def test_window_errors_are_the_overlap_ssd_of_every_window(shape):
    rng = np.random.default_rng(1)
    image = rng.random(shape) * np.array([1, 10, 1e-3] * 4)[:shape[2]]  # unequal scales
    patch, overlap = 8, 3
    windows = _Windows(image, patch, overlap)
    every = np.lib.stride_tricks.sliding_window_view(image, (patch, patch), axis=(0, 1))
    every = every.transpose(0, 1, 3, 4, 2).reshape(-1, patch, patch, shape[2])
    target = rng.random((patch, patch, shape[2]))
    for left, top in ((True, False), (False, True), (True, True)):
        band = np.zeros((patch, patch), bool)
        band[:, :overlap] |= left
        band[:overlap] |= top
        direct = (((every - target) ** 2).sum(-1) * band).sum((1, 2))
        np.testing.assert_allclose(windows.errors(target, left, top), direct, rtol=1e-9,
                                   atol=1e-9 * direct.max())
    assert not windows.errors(target, False, False).any()
    # A window's own pixels match it exactly, and nothing else does.
    own = windows.errors(image[5:5 + patch, 7:7 + patch], True, True)
    assert own.argmin() == 5 * windows.count[1] + 7 and own.min() < 1e-9 * own.max()


def test_quilting_a_tiling_image_reproduces_its_tiles():
    """A periodic image quilted with patches that fit its period: every overlap has an
    exact match, so the quilt is the same periodic image, shifted."""
    rng = np.random.default_rng(3)
    tile = rng.random((6, 6, 2)).astype(np.float32)
    image = np.tile(tile, (5, 5, 1))
    out, owner, source = quilt(image, (40, 44), patch=12, overlap=6, seed=2)
    assert out.dtype == np.float32 and out.shape == (40, 44, 2) and owner.min() >= 0
    # Quilting cuts and never blends: each pixel is the input pixel its source names.
    assert source.shape == (40, 44) and 0 <= source.min() and source.max() < 30 * 30
    np.testing.assert_array_equal(out, image.reshape(-1, 2)[source])
    period = [out[i:i + 6, j:j + 6] for i in range(0, 30, 6) for j in range(0, 36, 6)]
    np.testing.assert_allclose(period, np.broadcast_to(period[0], np.shape(period)),
                               atol=1e-6)
