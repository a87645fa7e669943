"""RGB overlay (Table 3) and misalignment shift (Table 4)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.saliency import render_rgb_overlay, shift_saliency


def test_shift_matches_the_formula_with_wraparound():
    H, W = 5, 7
    s = np.arange(H * W, dtype=np.float32).reshape(H, W)
    for dx, dy in [(2, 1), (-3, 4), (9, -6), (0, 0)]:
        got = np.asarray(shift_saliency(jnp.asarray(s), dx, dy))
        expected = np.empty_like(s)
        for y in range(H):
            for x in range(W):
                expected[y, x] = s[(y - dy) % H, (x - dx) % W]  # S_d(x, y) = S((x - dx) mod W, ...)
        np.testing.assert_array_equal(got, expected)


def test_shift_sign_moves_content_right_and_down():
    s = jnp.zeros((6, 8)).at[1, 2].set(1.0)
    out = shift_saliency(s, 3, 2)
    assert float(out[3, 5]) == 1.0 and float(out.sum()) == 1.0
    out = shift_saliency(s, -3, -2)  # wraps: column 2 - 3 = -1 -> 7, row 1 - 2 -> 5
    assert float(out[5, 7]) == 1.0


def test_shift_traced_batched_and_vmapped():
    rng = np.random.default_rng(0)
    s = jnp.asarray(rng.uniform(size=(3, 2, 6, 8)), jnp.float32)
    dxs, dys = jnp.array([1, -2, 5]), jnp.array([0, 3, -1])
    per_trial = jax.jit(jax.vmap(shift_saliency))(s, dxs, dys)  # one offset per trial, all cams
    for i in range(3):
        np.testing.assert_array_equal(per_trial[i], np.roll(s[i], (int(dys[i]), int(dxs[i])), axis=(-2, -1)))
    with pytest.raises(TypeError, match="dx"):
        shift_saliency(s, 1.5, 0)
    with pytest.raises(TypeError, match="dy"):
        shift_saliency(s, 1, jnp.float32(2.0))


def test_overlay_blend():
    rgb = jnp.full((4, 5, 3), 0.2)
    sal = jnp.zeros((4, 5)).at[1, 1].set(1.0).at[2, 3].set(0.5)
    out = render_rgb_overlay(rgb, sal, color=(1.0, 0.0, 0.0), alpha=0.8)
    assert out.shape == (4, 5, 3)
    np.testing.assert_allclose(out[0, 0], [0.2, 0.2, 0.2], atol=1e-7)  # no saliency: unchanged
    np.testing.assert_allclose(out[1, 1], [0.2 * 0.2 + 0.8, 0.2 * 0.2, 0.2 * 0.2], atol=1e-6)
    np.testing.assert_allclose(out[2, 3], [0.2 * 0.6 + 0.4, 0.2 * 0.6, 0.2 * 0.6], atol=1e-6)
    full = render_rgb_overlay(rgb, sal, color=(0.0, 1.0, 0.0))  # alpha 1: peak is pure colour
    np.testing.assert_allclose(full[1, 1], [0.0, 1.0, 0.0], atol=1e-7)
    assert float(out.min()) >= 0.0 and float(out.max()) <= 1.0
    # Batched over cameras; saliency broadcast against the image's leading axes.
    rgbs = jnp.stack([rgb, 1.0 - rgb])
    outs = jax.jit(render_rgb_overlay)(rgbs, jnp.stack([sal, sal]))
    shared = render_rgb_overlay(rgbs, sal)  # one map for both images
    for i in range(2):
        np.testing.assert_allclose(outs[i], render_rgb_overlay(rgbs[i], sal), atol=1e-7)
        np.testing.assert_allclose(shared[i], outs[i], atol=1e-7)
    np.testing.assert_allclose(outs[1, 1, 1], [1.0, 0.0, 0.0], atol=1e-7)


def test_overlay_bad_inputs():
    with pytest.raises(ValueError, match="rgb"):
        render_rgb_overlay(jnp.zeros((4, 5)), jnp.zeros((4, 5)))
    with pytest.raises(ValueError, match="saliency"):
        render_rgb_overlay(jnp.zeros((4, 5, 3)), jnp.zeros((5, 4)))
    with pytest.raises(ValueError, match="color"):
        render_rgb_overlay(jnp.zeros((4, 5, 3)), jnp.zeros((4, 5)), color=(2.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="alpha"):
        render_rgb_overlay(jnp.zeros((4, 5, 3)), jnp.zeros((4, 5)), alpha=1.5)
