"""Centre crop + area resize of native camera images, against PIL and a brute-force reference."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from rgbs_jax.runtime.images import area_weights, preprocess_image


def _area_brute(img, size):
    """Each output pixel = integral of the piecewise-constant input over its footprint (1/64 px)."""
    h, w = img.shape[:2]
    sub = 64
    fine = np.repeat(np.repeat(img.astype(np.float64), sub, 0), sub, 1)
    fy, fx = h * sub // size, w * sub // size
    assert fy * size == h * sub and fx * size == w * sub
    return fine.reshape(size, fy, size, fx, 3).mean(axis=(1, 3))


def test_integer_factor_matches_pil_box_on_centre_crop():
    rs = np.random.default_rng(0)
    img = rs.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    out = preprocess_image(img, 32)
    crop = img[:, 16:112]  # centre square 96 x 96
    ref = np.asarray(Image.fromarray(crop).resize((32, 32), Image.BOX))
    assert out.shape == (32, 32, 3) and out.dtype == np.uint8
    assert np.abs(out.astype(int) - ref.astype(int)).max() <= 1  # PIL rounds in fixed point


def test_fractional_factor_matches_brute_force_area():
    rs = np.random.default_rng(1)
    img = rs.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    out = preprocess_image(img, 32)  # 48 -> 32: factor 1.5
    ref = _area_brute(img[:, 8:56], 32)
    assert np.abs(out.astype(np.float64) - ref).max() <= 0.5 + 1e-9


def test_odd_margin_puts_extra_pixel_right():
    img = np.zeros((4, 7, 3), np.uint8)
    img[:, 1:5] = 200  # crop box x0 = (7 - 4) // 2 = 1
    np.testing.assert_array_equal(preprocess_image(img, 4), np.full((4, 4, 3), 200, np.uint8))


def test_weights_rows_sum_to_one():
    for n_in, n_out in [(480, 224), (201, 67), (10, 3)]:
        a = area_weights(n_in, n_out)
        np.testing.assert_allclose(a.sum(1), 1.0)
        assert (a >= 0).all()


def test_bad_images_refused():
    with pytest.raises(TypeError, match="uint8"):
        preprocess_image(np.zeros((64, 64, 3), np.float32), 32)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        preprocess_image(np.zeros((64, 64), np.uint8), 32)
    with pytest.raises(ValueError, match="smaller than"):
        preprocess_image(np.zeros((20, 40, 3), np.uint8), 32)


def test_integral_image_resize_equals_weight_matrix():
    from rgbs_jax.runtime.images import _area_resize_axis

    rs = np.random.default_rng(2)
    for n_in, n_out in [(480, 224), (201, 67), (67, 67), (10, 3)]:
        x = rs.uniform(0, 255, (n_in, 5, 3))
        np.testing.assert_allclose(
            _area_resize_axis(x, n_out), np.einsum("ij,jkc->ikc", area_weights(n_in, n_out), x), atol=1e-9
        )
