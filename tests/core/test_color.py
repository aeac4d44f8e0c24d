"""Display-referred images through OpenColorIO."""

import numpy as np
import pytest

from pipeline.core.color import display_image, display_view, ocio_config
from pipeline.core.errors import InputError


def test_display_image_is_8_bit_monotonic_and_hdr_safe():
    ramp = np.geomspace(1e-4, 1e3, 64).astype(np.float32)  # HDR: far above 1
    image = display_image(np.repeat(ramp[None, :, None], 3, axis=2))
    assert image.dtype == np.uint8 and image.shape == (1, 64, 3)
    assert (np.diff(image[0, :, 1].astype(int)) >= 0).all()
    assert image[0, 0, 1] < 5 and image[0, -1, 1] > 240
    raw = display_image(np.full((1, 1, 3), 0.5, np.float32), view="Raw")
    assert raw[0, 0, 0] == 128  # Raw passes values through: only quantized


def test_bad_pixels_and_names_are_refused():
    image = np.zeros((4, 5, 3), np.float32)
    image[2, 3, 1] = np.nan
    with pytest.raises(InputError, match=r"pixel \(row 2, column 3\) is NaN"):
        display_image(image)
    with pytest.raises(InputError, match="no display 'Nope'"):
        display_view(ocio_config(), "Nope")
    with pytest.raises(InputError, match=r"needs an \(H, W, 3\) image"):
        display_image(np.zeros((4, 4)))
