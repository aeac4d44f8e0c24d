"""Bands of a TSV-BRDF stack: staged from the folder they are the arrays in memory."""

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.exr import read_exr, read_exr_rows, write_exr
from pipeline.core.synthetic import synthesize
from pipeline.core.tsv import TsvBrdf
from pipeline.fit.tiles import FolderTiles, MemoryTiles, stage_band, tile_bands


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiles")
    tsv = synthesize("rusting", (23, 17), 7, noise=0.01, seed=1).tsv
    tsv.values[3, 5, 6, 2] = np.nan  # a hole: invalid whatever the mask says
    tsv.valid[4, 10, 2, 0] = False
    tsv.write(root / "tsv")
    tsv = TsvBrdf.read(root / "tsv")
    head = TsvBrdf.read_header(root / "tsv")
    bands = tile_bands(head.shape, 17 * 4)  # four rows each, the last three
    tiles = FolderTiles(root / "bands", head.shape, head.n_frames, bands)
    (root / "bands").mkdir()
    for y0, y1 in bands:
        stage_band(tiles, head.path, head.frames, y0, y1)
    return tsv, tiles


def test_bands_cover_the_image_in_whole_rows():
    assert tile_bands((23, 17), 68) == [(0, 4), (4, 8), (8, 12), (12, 16), (16, 20), (20, 23)]
    assert tile_bands((5, 100), 10) == [(y, y + 1) for y in range(5)]  # at least one row


def test_staged_bands_are_the_stack_in_memory(stack):
    tsv, tiles = stack
    memory = MemoryTiles(tsv)
    for k in range(5):
        for y0, y1 in [(0, 23), (3, 9), (7, 8), (19, 23)]:  # across band edges too
            for a, b in zip(tiles.block(k, y0, y1), memory.block(k, y0, y1), strict=True):
                np.testing.assert_array_equal(a, b)
        index = np.array([0, 5 * 17 + 6, 300, 200, 17 * 23 - 1])
        for a, b in zip(tiles.pixels(k, index), memory.pixels(k, index), strict=True):
            np.testing.assert_array_equal(a, b)
    values, valid = memory.block(2, 5, 6)
    assert values.shape == (17, 7) and not valid[6, 3]  # pixel-major, NaN invalid
    assert not memory.block(0, 10, 11)[1][2, 4]


def test_pixel_major_copies_are_the_transpose_whatever_the_step():
    from pipeline.fit.tiles import _pixel_major

    frames = np.random.default_rng(4).normal(size=(6, 9, 11, 5)).astype(np.float32)
    expected = frames[:, 2:8, :, 3].reshape(6, -1).T
    for step in (1, 7, 66, 2048):
        out = _pixel_major(frames[:, 2:8, :, 3], step)
        assert out.flags.c_contiguous
        np.testing.assert_array_equal(out, expected)


def test_a_frame_without_a_parameter_is_named(stack, tmp_path):
    _, tiles = stack
    frame = tmp_path / "frame_0000.exr"
    write_exr(frame, {"Kd.R": np.zeros((23, 17))})
    with pytest.raises(InputError, match=r"frame_0000\.exr: frame 0 has no channel Kd\.G"):
        stage_band(tiles, str(tmp_path), ["frame_0000.exr"], 0, 4)


def test_rows_of_an_exr_are_its_rows(tmp_path):
    rng = np.random.default_rng(0)
    channels = {"a": rng.random((70, 9)), "mask.a": rng.random((70, 9)) > 0.5}
    write_exr(tmp_path / "x.exr", channels)
    full = read_exr(tmp_path / "x.exr")
    for y0, y1 in [(0, 70), (13, 47), (69, 70)]:
        rows = read_exr_rows(tmp_path / "x.exr", y0, y1)
        assert sorted(rows) == sorted(full)
        for name in full:
            np.testing.assert_array_equal(rows[name], full[name][y0:y1])
    with pytest.raises(InputError, match="outside its 70 rows"):
        read_exr_rows(tmp_path / "x.exr", 60, 71)
    (tmp_path / "bad.exr").write_bytes(b"not an image")
    with pytest.raises(InputError, match=r"bad\.exr: cannot read the image"):
        read_exr_rows(tmp_path / "bad.exr", 0, 1)
