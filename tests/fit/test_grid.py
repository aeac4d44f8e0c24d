"""The fit's image-wide map operations against scipy.ndimage and scipy.sparse.csgraph,
whose results they replace: the same, bit for bit, ties included."""

import numpy as np
import pytest
from scipy import ndimage
from scipy.sparse import coo_array
from scipy.sparse.csgraph import connected_components

from pipeline.fit.grid import box3_count, median5, nearest_valid, neighbour_mean, regions


def _masks():
    rng = np.random.default_rng(3)
    yield rng.random((120, 90)) < 0.5
    yield rng.random((64, 64)) < 0.995
    yield rng.random((37, 53)) < 0.01
    lattice = np.zeros((40, 41), bool)
    lattice[::4, ::3] = True  # many pixels equally near two or four valid ones
    yield lattice
    corners = np.zeros((25, 25), bool)
    corners[0, 0] = corners[-1, -1] = corners[0, -1] = True
    yield corners
    yield rng.random((1, 17)) < 0.3
    yield rng.random((17, 1)) < 0.3


@pytest.mark.parametrize("valid", list(_masks()), ids=lambda m: f"{m.shape}-{m.mean():.3f}")
def test_nearest_valid_is_scipys_feature_transform(valid):
    _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
    np.testing.assert_array_equal(nearest_valid(valid), (iy * valid.shape[1] + ix).ravel())


def test_nearest_valid_without_any_valid_pixel():
    np.testing.assert_array_equal(nearest_valid(np.zeros((3, 4), bool)), -1)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        nearest_valid(np.ones(5, bool))


def test_regions_are_scipys_connected_components():
    rng = np.random.default_rng(5)
    h, w = 90, 70
    right, down = rng.random((h, w - 1)) < 0.55, rng.random((h - 1, w)) < 0.55
    idx = np.arange(h * w).reshape(h, w)
    rows = np.concatenate([idx[:, :-1][right], idx[:-1][down]])
    cols = np.concatenate([idx[:, 1:][right], idx[1:][down]])
    graph = coo_array((np.ones(rows.size, np.int8), (rows, cols)), shape=(h * w, h * w))
    _, expected = connected_components(graph, directed=False)
    np.testing.assert_array_equal(regions(right, down), expected)
    with pytest.raises(ValueError, match="disagree"):
        regions(right, down[:-1])


def test_median5_and_neighbour_mean_are_scipys_filters():
    rng = np.random.default_rng(9)
    f = rng.normal(size=(31, 47))
    for g in (f, rng.integers(0, 3, (40, 33)).astype(float), f[:4, :3]):  # ties; tiny maps
        expected = ndimage.median_filter(ndimage.median_filter(g, size=(1, 5), mode="nearest"),
                                         size=(5, 1), mode="nearest")
        np.testing.assert_array_equal(median5(g), expected)
    cross = np.array([[0.0, 0.25, 0.0], [0.25, 0.0, 0.25], [0.0, 0.25, 0.0]])
    np.testing.assert_array_equal(neighbour_mean(f), ndimage.convolve(f, cross, mode="nearest"))


@pytest.mark.parametrize("mask", list(_masks()), ids=lambda m: f"{m.shape}-{m.mean():.3f}")
def test_box3_count_is_a_3x3_sum_with_edges_replicated(mask):
    expected = ndimage.uniform_filter(mask.astype(float), 3, mode="nearest") * 9
    np.testing.assert_array_equal(box3_count(mask), np.rint(expected).astype(int))
