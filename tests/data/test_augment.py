"""Augmentation keeps RGB and saliency aligned; matches a NumPy crop; eval is deterministic."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.data.augment import AugmentConfig, augment_images, crop_size, erase_images

B, T, C, H, W = 6, 2, 2, 20, 24


def _marked_images(seed=0):
    """Random RGB with one marked pixel per image and a Gaussian saliency blob centred on it."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 200, size=(B, T, C, H, W, 3), dtype=np.uint8)
    ys = rng.integers(6, H - 6, size=(B, T, C))  # survives every crop used here
    xs = rng.integers(6, W - 6, size=(B, T, C))
    yy, xx = np.mgrid[:H, :W]
    sal = np.exp(-((yy - ys[..., None, None]) ** 2 + (xx - xs[..., None, None]) ** 2) / (2 * 1.5**2))
    idx = np.indices((B, T, C)).reshape(3, -1)
    rgb[idx[0], idx[1], idx[2], ys.reshape(-1), xs.reshape(-1)] = (255, 255, 255)
    return rgb, sal.astype(np.float32), ys, xs


def _np_crop(img, oy, ox, h, w):
    return img[oy : oy + h, ox : ox + w]


def _offsets_from_mark(out_rgb, ys, xs):
    white = (np.asarray(out_rgb) == 255).all(-1)  # (B, T, C, h, w)
    pos = np.argwhere(white.reshape(-1, *white.shape[-2:]))
    assert len(pos) == B * T * C  # each marked pixel survives exactly once
    ny, nx = pos[:, 1].reshape(B, T, C), pos[:, 2].reshape(B, T, C)
    return ys - ny, xs - nx


@pytest.mark.parametrize("kind", ["crop", "shift"])
def test_train_keeps_rgb_and_saliency_aligned(kind):
    cfg = AugmentConfig(kind=kind, crop_ratio=0.8, pad=3)
    rgb, sal, ys, xs = _marked_images()
    f = jax.jit(augment_images, static_argnames=("cfg", "train", "shared_axes"))
    out_rgb, out_sal = f(jax.random.PRNGKey(1), jnp.asarray(rgb), jnp.asarray(sal), cfg=cfg, train=True)
    h, w = crop_size(cfg, (H, W))
    assert out_rgb.shape == (B, T, C, h, w, 3) and out_sal.shape == (B, T, C, h, w)
    assert out_rgb.dtype == jnp.uint8
    oy, ox = _offsets_from_mark(out_rgb, ys, xs)
    # the saliency peak sits under the marked RGB pixel in every image
    flat = np.asarray(out_sal).reshape(B, T, C, -1).argmax(-1)
    np.testing.assert_array_equal(flat // w, ys - oy)
    np.testing.assert_array_equal(flat % w, xs - ox)
    # whole images equal a NumPy crop at the recovered offset (shift: of the padded image)
    p = cfg.pad if kind == "shift" else 0
    rgb_p = np.pad(rgb, [(0, 0)] * 3 + [(p, p), (p, p), (0, 0)], mode="edge")
    sal_p = np.pad(sal, [(0, 0)] * 3 + [(p, p), (p, p)])
    for b, t, c in np.ndindex(B, T, C):
        y0, x0 = oy[b, t, c] + p, ox[b, t, c] + p
        assert 0 <= y0 <= rgb_p.shape[3] - h and 0 <= x0 <= rgb_p.shape[4] - w
        np.testing.assert_array_equal(out_rgb[b, t, c], _np_crop(rgb_p[b, t, c], y0, x0, h, w))
        np.testing.assert_array_equal(out_sal[b, t, c], _np_crop(sal_p[b, t, c], y0, x0, h, w))
    # random per sample and per camera
    assert len({(int(a), int(b)) for a, b in zip(oy.ravel(), ox.ravel())}) > 4
    assert (oy[:, :, 0] != oy[:, :, 1]).any() or (ox[:, :, 0] != ox[:, :, 1]).any()


def test_shared_time_axis():
    cfg = AugmentConfig(kind="crop", crop_ratio=0.75)
    rgb, sal, ys, xs = _marked_images(3)
    out_rgb, _ = augment_images(jax.random.PRNGKey(7), jnp.asarray(rgb), jnp.asarray(sal), cfg, True, shared_axes=(1,))
    oy, ox = _offsets_from_mark(out_rgb, ys, xs)
    np.testing.assert_array_equal(oy[:, 0], oy[:, 1])
    np.testing.assert_array_equal(ox[:, 0], ox[:, 1])
    assert len(set(oy[:, 0].ravel().tolist())) > 1


@pytest.mark.parametrize("kind", ["crop", "shift", "none"])
def test_eval_deterministic_and_same_size_as_train(kind):
    cfg = AugmentConfig(kind=kind)  # crop 0.95: 20x24 -> 19x23
    rgb, sal, _, _ = _marked_images(5)
    rgb, sal = jnp.asarray(rgb), jnp.asarray(sal)
    e1 = augment_images(jax.random.PRNGKey(0), rgb, sal, cfg, train=False)
    e2 = augment_images(jax.random.PRNGKey(99), rgb, sal, cfg, train=False)
    tr = augment_images(jax.random.PRNGKey(0), rgb, sal, cfg, train=True)
    np.testing.assert_array_equal(e1[0], e2[0])
    np.testing.assert_array_equal(e1[1], e2[1])
    assert e1[0].shape == tr[0].shape and e1[1].shape == tr[1].shape
    h, w = crop_size(cfg, (H, W))
    if kind == "crop":
        assert (h, w) == (19, 23)
        oy, ox = (H - h) // 2, (W - w) // 2
        np.testing.assert_array_equal(e1[0], np.asarray(rgb)[..., oy : oy + h, ox : ox + w, :])
        np.testing.assert_array_equal(e1[1], np.asarray(sal)[..., oy : oy + h, ox : ox + w])
    else:  # identity at eval
        np.testing.assert_array_equal(e1[0], rgb)
        np.testing.assert_array_equal(e1[1], sal)


def test_single_image_without_saliency_and_errors():
    img = jnp.arange(10 * 10 * 3, dtype=jnp.float32).reshape(10, 10, 3)
    out, sal = augment_images(jax.random.PRNGKey(0), img, None, AugmentConfig(crop_ratio=0.5), True)
    assert out.shape == (5, 5, 3) and sal is None
    with pytest.raises(ValueError, match="saliency must have shape"):
        augment_images(jax.random.PRNGKey(0), img, jnp.zeros((10, 9)), AugmentConfig(), True)
    with pytest.raises(ValueError, match="rgb must have shape"):
        augment_images(jax.random.PRNGKey(0), jnp.zeros((10, 10)), None, AugmentConfig(), True)
    with pytest.raises(ValueError, match="kind must be one of"):
        AugmentConfig(kind="rotate")
    with pytest.raises(ValueError, match="crop_ratio"):
        AugmentConfig(crop_ratio=1.5)


def _black_square(img):
    """(y0, x0, h, w) of the bounding box of an image's all-black pixels, or None (NumPy)."""
    ys, xs = np.nonzero(np.all(img == 0, axis=-1))
    if ys.size == 0:
        return None
    return ys.min(), xs.min(), ys.max() - ys.min() + 1, xs.max() - xs.min() + 1


def test_erase_images_blacks_one_square_of_the_given_size():
    # images of values in [0.1, 1] (no black pixel of their own), (B, T_o, C, H, W, 3)
    B, T, C, H, W = 64, 2, 2, 20, 30
    rgb = jax.random.uniform(jax.random.key(0), (B, T, C, H, W, 3), minval=0.1, maxval=1.0)
    out = np.asarray(erase_images(jax.random.key(1), rgb, prob=0.5, fraction=0.3, shared_axes=(1,)))
    rgb = np.asarray(rgb)
    sh, sw = round(0.3 * H), round(0.3 * W)
    erased = 0
    for b in range(B):
        for c in range(C):
            boxes = [_black_square(out[b, t, c]) for t in range(T)]
            assert boxes[0] == boxes[1], "the T_o frames of a sample must be erased alike"
            if boxes[0] is None:
                np.testing.assert_array_equal(out[b, :, c], rgb[b, :, c])
                continue
            erased += 1
            y0, x0, h, w = boxes[0]
            assert (h, w) == (sh, sw)
            expect = rgb[b, :, c].copy()
            expect[:, y0 : y0 + h, x0 : x0 + w] = 0
            np.testing.assert_array_equal(out[b, :, c], expect)  # only the square changed
    # 128 camera images at p = 0.5: 64 +- 5.7 expected; 4 sigma either way
    assert 41 <= erased <= 87, erased


def test_erase_images_positions_cover_the_image_and_edges():
    H = W = 10
    rgb = jnp.ones((400, H, W, 3), jnp.uint8)
    out = np.asarray(erase_images(jax.random.key(2), rgb, prob=1.0, fraction=0.5))
    assert out.dtype == np.uint8
    boxes = [_black_square(o) for o in out]
    assert all(b is not None and b[2:] == (5, 5) for b in boxes)
    corners = {(b[0], b[1]) for b in boxes}
    assert corners == {(y, x) for y in range(6) for x in range(6)}  # every place a 5x5 fits


def test_erase_images_off_and_errors():
    rgb = jnp.ones((2, 8, 8, 3))
    assert erase_images(jax.random.key(0), rgb, prob=0.0, fraction=0.5) is rgb
    full = erase_images(jax.random.key(0), rgb, prob=1.0, fraction=1.0)
    assert float(jnp.abs(full).max()) == 0.0
    with pytest.raises(ValueError, match="prob"):
        erase_images(jax.random.key(0), rgb, prob=1.5, fraction=0.5)
    with pytest.raises(ValueError, match="fraction"):
        erase_images(jax.random.key(0), rgb, prob=0.5, fraction=0.0)
    with pytest.raises(ValueError, match="shared_axes"):
        erase_images(jax.random.key(0), rgb, prob=0.5, fraction=0.5, shared_axes=(3,))
