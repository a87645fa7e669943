"""ResNet-18 trunk, zero-init RGB-S stem, spatial softmax and the per-camera encoder."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rgbs_jax.models.encoder import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ImageEncoder,
    MultiCameraEncoder,
    rgbs_input,
)
from rgbs_jax.models.resnet import ResNet18, count_params, zero_init_stem
from rgbs_jax.models.spatial_softmax import SpatialSoftmax, expected_keypoints, keypoint_grid

KEY = jax.random.PRNGKey(0)


def _images(key, n=2, h=64, w=64):
    # >= 33 px: a 32 px image gives a 1x1 trunk map, on which spatial softmax is constant.
    k1, k2 = jax.random.split(key)
    return jax.random.uniform(k1, (n, h, w, 3)), jax.random.uniform(k2, (n, h, w))


# ----------------------------------------------------------------------------- trunk


def test_resnet18_parameter_count_matches_torchvision():
    shapes = jax.eval_shape(ResNet18().init, KEY, jnp.zeros((1, 64, 64, 3)))
    n = count_params(shapes["params"])
    fc = 512 * 1000 + 1000
    print(
        f"\nResNet-18 trunk params: {n:,} (+ fc {fc:,} = {n + fc:,}); "
        f"batch_stats {count_params(shapes['batch_stats']):,}"
    )
    assert n == 11_176_512
    assert n + fc == 11_689_512
    # BN running statistics are state, not parameters: 2 per BN channel (mean, var).
    assert count_params(shapes["batch_stats"]) == 9_600
    s4 = jax.eval_shape(ResNet18(in_channels=4).init, KEY, jnp.zeros((1, 64, 64, 4)))
    assert count_params(s4["params"]) == n + 7 * 7 * 64  # one extra stem input channel
    sg = jax.eval_shape(ResNet18(norm="group").init, KEY, jnp.zeros((1, 64, 64, 3)))
    assert set(sg) == {"params"} and count_params(sg["params"]) == n


@pytest.mark.parametrize("h,w", [(32, 32), (37, 45), (224, 224)])
def test_trunk_output_shape_is_ceil_over_32(h, w):
    out = jax.eval_shape(
        lambda x: ResNet18().init_with_output(KEY, x)[0], jax.ShapeDtypeStruct((2, h, w, 3), jnp.float32)
    )
    assert out.shape == (2, -(-h // 32), -(-w // 32), 512)


def _np_conv(x, k, stride, pad):
    """NumPy NHWC x HWIO convolution with symmetric zero padding (reference)."""
    x = np.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
    kh, kw = k.shape[:2]
    ho = (x.shape[1] - kh) // stride + 1
    wo = (x.shape[2] - kw) // stride + 1
    out = np.zeros((x.shape[0], ho, wo, k.shape[3]))
    for i in range(kh):
        for j in range(kw):
            patch = x[:, i : i + stride * ho : stride, j : j + stride * wo : stride, :]
            out += patch @ k[i, j]
    return out


def _np_maxpool(x):
    x = np.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), constant_values=-np.inf)
    ho, wo = (x.shape[1] - 3) // 2 + 1, (x.shape[2] - 3) // 2 + 1
    out = np.full((x.shape[0], ho, wo, x.shape[3]), -np.inf)
    for i in range(3):
        for j in range(3):
            out = np.maximum(out, x[:, i : i + 2 * ho : 2, j : j + 2 * wo : 2])
    return out


def test_group_norm_stem_matches_numpy_reference():
    """conv 7x7/2 pad 3 -> GroupNorm(64 // 16 groups) -> ReLU -> maxpool 3x3/2 pad 1, in NumPy."""
    x = jax.random.normal(KEY, (2, 19, 23, 4))
    model = ResNet18(in_channels=4, norm="group")
    v = model.init(KEY, x, stop_at="stem")
    p = jax.tree_util.tree_map(np.asarray, v["params"])
    # Make the saliency weights non-zero and the GN affine non-trivial to test them too.
    rng = np.random.default_rng(0)
    p["conv1"]["kernel"] = rng.normal(size=p["conv1"]["kernel"].shape).astype(np.float32) * 0.1
    p["bn1"]["scale"] = rng.normal(size=64).astype(np.float32)
    p["bn1"]["bias"] = rng.normal(size=64).astype(np.float32)
    y = np.asarray(model.apply({"params": p}, x, stop_at="stem"))

    h = _np_conv(np.asarray(x, np.float64), p["conv1"]["kernel"], 2, 3)
    n, hh, ww, c = h.shape
    g = h.reshape(n, hh, ww, 4, c // 4)  # 4 groups of 16 channels
    mu = g.mean(axis=(1, 2, 4), keepdims=True)
    var = g.var(axis=(1, 2, 4), keepdims=True)
    h = ((g - mu) / np.sqrt(var + 1e-5)).reshape(h.shape) * p["bn1"]["scale"] + p["bn1"]["bias"]
    ref = _np_maxpool(np.maximum(h, 0.0))
    assert y.shape == ref.shape == (2, 5, 6, 64)
    np.testing.assert_allclose(y, ref, atol=2e-4, rtol=1e-4)


def test_frozen_batchnorm_statistics_are_never_updated():
    x = jax.random.normal(KEY, (2, 32, 32, 3)) * 3 + 1
    model = ResNet18(width=16)
    v = model.init(KEY, x, stop_at="layer1")
    stats = jax.tree_util.tree_map(lambda a: a * 1.3 + 0.05, v["batch_stats"])  # non-default stats
    v = {"params": v["params"], "batch_stats": stats}
    y, mutated = model.apply(v, x, stop_at="layer1", mutable=["batch_stats"])
    for a, b in zip(jax.tree_util.tree_leaves(mutated["batch_stats"]), jax.tree_util.tree_leaves(stats)):
        np.testing.assert_array_equal(a, b)
    # The running statistics are what normalizes: changing them changes the output.
    v2 = {"params": v["params"], "batch_stats": jax.tree_util.tree_map(lambda a: a * 2, stats)}
    assert float(jnp.abs(y).max()) > 0
    assert not np.allclose(model.apply(v2, x, stop_at="layer1"), y)


def test_zero_init_stem():
    k = jax.random.normal(KEY, (7, 7, 3, 64))
    k4 = zero_init_stem(k)
    assert k4.shape == (7, 7, 4, 64)
    np.testing.assert_array_equal(k4[:, :, :3], k)
    assert np.all(np.asarray(k4[:, :, 3]) == 0.0)
    with pytest.raises(ValueError, match="3 input channels"):
        zero_init_stem(jnp.zeros((7, 7, 4, 64)))
    with pytest.raises(ValueError, match="extra_channels"):
        zero_init_stem(k, 0)


# ----------------------------------------------------------------------------- spatial softmax


def test_spatial_softmax_matches_numpy_reference():
    logits = np.random.default_rng(1).normal(size=(3, 5, 7, 4)).astype(np.float32) * 3
    got = np.asarray(expected_keypoints(jnp.asarray(logits), 0.7))
    n, h, w, k = logits.shape
    ref = np.zeros((n, 2 * k))
    xs, ys = np.linspace(-1, 1, w), np.linspace(-1, 1, h)
    for b in range(n):
        for c in range(k):
            a = np.exp(logits[b, :, :, c] / 0.7)
            a /= a.sum()
            ref[b, 2 * c] = (a * xs[None, :]).sum()
            ref[b, 2 * c + 1] = (a * ys[:, None]).sum()
    np.testing.assert_allclose(got, ref, atol=1e-5)


def test_spatial_softmax_peak_lands_on_pixel_centre():
    h, w = 6, 9
    logits = jnp.full((1, h, w, 2), -1e4).at[0, 2, 7, 0].set(0.0).at[0, 5, 0, 1].set(0.0)
    kp = np.asarray(expected_keypoints(logits))
    np.testing.assert_allclose(kp[0], [-1 + 2 * 7 / 8, -1 + 2 * 2 / 5, -1.0, 1.0], atol=1e-6)
    assert keypoint_grid(h, w).shape == (h * w, 2)


def test_spatial_softmax_module_and_learnable_temperature():
    x = jax.random.normal(KEY, (2, 4, 4, 16))
    m = SpatialSoftmax(num_keypoints=32, learnable_temperature=True, temperature=2.0)
    v = m.init(KEY, x)
    assert v["params"]["keypoint_conv"]["kernel"].shape == (1, 1, 16, 32)
    assert float(v["params"]["temperature"]) == 2.0
    y = m.apply(v, x)
    assert y.shape == (2, 64) and np.all(np.abs(np.asarray(y)) <= 1.0)
    g = jax.grad(lambda p: m.apply({"params": p}, x)[:, ::2].sum())(v["params"])
    assert float(jnp.abs(g["temperature"])) > 0
    assert "temperature" not in SpatialSoftmax().init(KEY, x)["params"]


# ----------------------------------------------------------------------------- encoder


def test_rgbs_input_channel_order_and_normalization():
    rgb, s = _images(KEY, 1, 4, 5)
    x = np.asarray(rgbs_input(rgb, s))
    assert x.shape == (1, 4, 5, 4)
    np.testing.assert_allclose(x[..., :3], (np.asarray(rgb) - IMAGENET_MEAN) / IMAGENET_STD, atol=1e-6)
    np.testing.assert_array_equal(x[..., 3], np.asarray(s))  # saliency is not normalized
    with pytest.raises(ValueError, match="saliency"):
        rgbs_input(rgb, s[..., :3])


def _rgbs_from_rgb(v_rgb):
    """RGB-S encoder variables built from RGB encoder variables (zero saliency slice)."""
    v = jax.tree_util.tree_map(lambda a: a, v_rgb)
    stem = v["params"]["trunk"]["conv1"]
    v["params"]["trunk"]["conv1"] = {"kernel": zero_init_stem(stem["kernel"])}
    return v


@pytest.mark.parametrize("norm", ["batch", "group"])
def test_rgbs_encoder_equals_rgb_encoder_at_init(norm):
    rgb, s = _images(KEY)
    enc_rgb = ImageEncoder(mode="rgb", norm=norm)
    enc_s = ImageEncoder(mode="early", norm=norm)
    v_rgb = enc_rgb.init(KEY, rgb)
    f_rgb = enc_rgb.apply(v_rgb, rgb)
    apply_s = jax.jit(enc_s.apply)
    # (a) built explicitly from the RGB weights
    v_s = _rgbs_from_rgb(v_rgb)
    for key in range(3):
        sal = jax.random.uniform(jax.random.PRNGKey(10 + key), s.shape)
        np.testing.assert_allclose(apply_s(v_s, rgb, sal), f_rgb, atol=1e-5, rtol=1e-5)
    # (b) the module's own init with the same key: identical RGB slice, zero saliency slice
    v_init = enc_s.init(KEY, rgb, s)
    k4 = v_init["params"]["trunk"]["conv1"]["kernel"]
    assert k4.shape == (7, 7, 4, 64)
    assert np.all(np.asarray(k4[:, :, 3]) == 0.0)
    np.testing.assert_array_equal(k4[:, :, :3], v_rgb["params"]["trunk"]["conv1"]["kernel"])
    np.testing.assert_allclose(apply_s(v_init, rgb, s), f_rgb, atol=1e-5, rtol=1e-5)
    # not trivially constant features: they depend on the RGB image
    rgb2 = jax.random.uniform(jax.random.PRNGKey(5), rgb.shape)
    assert not np.allclose(apply_s(v_s, rgb2, s), f_rgb, atol=1e-4)


def test_saliency_weights_become_nonzero_after_one_adam_step():
    rgb, s = _images(KEY)
    enc = ImageEncoder(mode="early", width=16)
    v = enc.init(KEY, rgb, s)
    target = jax.random.normal(jax.random.PRNGKey(3), (2, 64))

    def loss(params):
        f = enc.apply({"params": params, "batch_stats": v["batch_stats"]}, rgb, s)
        return jnp.mean((f - target) ** 2)

    opt = optax.adam(1e-3)
    grads = jax.jit(jax.grad(loss))(v["params"])
    g_s = np.asarray(grads["trunk"]["conv1"]["kernel"][:, :, 3])  # (7, 7, 16)
    assert np.abs(g_s).max() > 0  # the loss depends on the saliency weights
    updates, _ = opt.update(grads, opt.init(v["params"]), v["params"])
    new = optax.apply_updates(v["params"], updates)
    w_s = np.asarray(new["trunk"]["conv1"]["kernel"][:, :, 3])
    assert np.count_nonzero(w_s) > 0.5 * w_s.size
    # and then the output depends on the saliency map
    s2 = jax.random.uniform(jax.random.PRNGKey(4), s.shape)
    vv = {"params": new, "batch_stats": v["batch_stats"]}
    apply = jax.jit(enc.apply)
    assert not np.allclose(apply(vv, rgb, s), apply(vv, rgb, s2), atol=1e-6)


def test_mid_fusion_encoder_equals_rgb_at_init_and_learns():
    rgb, s = _images(KEY)
    enc_rgb, enc_mid = ImageEncoder(mode="rgb", width=16), ImageEncoder(mode="mid", width=16)
    v_rgb = enc_rgb.init(KEY, rgb)
    v_mid = enc_mid.init(jax.random.PRNGKey(7), rgb, s)  # other key: trunk copied below
    v_mid["params"] = {**v_rgb["params"], "saliency_branch": v_mid["params"]["saliency_branch"]}
    v_mid["batch_stats"] = v_rgb["batch_stats"]
    np.testing.assert_allclose(enc_mid.apply(v_mid, rgb, s), enc_rgb.apply(v_rgb, rgb), atol=1e-5)
    proj = v_mid["params"]["saliency_branch"]["zero_proj"]
    assert np.all(np.asarray(proj["kernel"]) == 0) and np.all(np.asarray(proj["bias"]) == 0)
    grads = jax.jit(jax.grad(lambda p: enc_mid.apply({**v_mid, "params": p}, rgb, s).sum()))(v_mid["params"])
    assert np.abs(np.asarray(grads["saliency_branch"]["zero_proj"]["kernel"])).max() > 0


@pytest.mark.parametrize("stage", ["stem", "layer1", "layer2", "layer3"])
def test_mid_fusion_branch_matches_every_stage(stage):
    rgb, s = _images(KEY, 1, 37, 45)  # odd sizes: branch must follow the trunk's ceil halving
    enc = ImageEncoder(mode="mid", mid_stage=stage, width=16)
    out = jax.eval_shape(lambda a, b: enc.init_with_output(KEY, a, b)[0], rgb, s)
    assert out.shape == (1, 64)


def test_multi_camera_shared_and_separate():
    rgb = jax.random.uniform(KEY, (2, 2, 64, 64, 3))
    rgb = rgb.at[:, 1].set(rgb[:, 0])  # both cameras see the same image
    for share in (True, False):
        enc = MultiCameraEncoder(num_cameras=2, share=share, width=16, feature_dim=8)
        v = enc.init(KEY, rgb)
        f = np.asarray(enc.apply(v, rgb))
        assert f.shape == (2, 16)
        same = np.allclose(f[:, :8], f[:, 8:])
        assert same == share  # shared weights -> same features for the same image
        names = set(v["params"])
        assert names == ({"encoder"} if share else {"encoder_0", "encoder_1"})
    with pytest.raises(ValueError, match="rgb must be"):
        MultiCameraEncoder(num_cameras=3, width=16).init(KEY, rgb)


def test_feature_activation_none_is_the_linear_projection_before_the_relu():
    """feature_activation="none" (robomimic's VisualCore) returns the output Linear itself, the
    same numbers that "relu" (the paper's, LeRobot's) clips at zero, with the same parameters;
    so it has negative features, which a dead ReLU unit never passes on."""
    rgb, s = _images(KEY)
    relu = ImageEncoder(mode="early", width=16, feature_dim=8, num_keypoints=4)
    linear = ImageEncoder(mode="early", width=16, feature_dim=8, num_keypoints=4, feature_activation="none")
    v = relu.init(KEY, rgb, s)
    assert jax.tree_util.tree_structure(v) == jax.tree_util.tree_structure(linear.init(KEY, rgb, s))
    f_relu, f_lin = np.asarray(relu.apply(v, rgb, s)), np.asarray(linear.apply(v, rgb, s))
    np.testing.assert_array_equal(f_relu, np.maximum(f_lin, 0.0))
    assert (f_lin < 0).any() and (f_relu >= 0).all()
    mc = MultiCameraEncoder(num_cameras=2, width=16, feature_dim=8, feature_activation="none")
    rgb2 = jnp.stack([rgb, rgb], axis=1)
    assert (np.asarray(mc.apply(mc.init(KEY, rgb2), rgb2)) < 0).any()
    with pytest.raises(ValueError, match="feature_activation"):
        ImageEncoder(feature_activation="gelu").init(KEY, rgb)


def test_last_stage_layer3_reads_the_stride_16_map():
    """last_stage="layer3": the spatial softmax and output Linear read ResNet18(stop_at="layer3")'s
    map (4 x 4 at 61 px, where layer4's is 2 x 2), computed here from the same parameters by the
    trunk and SpatialSoftmax modules directly; no layer4 weights are created."""
    rgb, s = _images(KEY, h=61, w=61)
    enc = ImageEncoder(mode="early", norm="group", width=16, num_keypoints=4, feature_dim=8, last_stage="layer3")
    v = enc.init(KEY, rgb, s)
    trunk_params = v["params"]["trunk"]
    assert not any(k.startswith("layer4") for k in trunk_params) and "layer3_1" in trunk_params
    h = ResNet18(in_channels=4, norm="group", width=16).apply(
        {"params": trunk_params}, rgbs_input(rgb, s), stop_at="layer3"
    )
    assert h.shape == (2, 4, 4, 64)
    kp = SpatialSoftmax(4).apply({"params": v["params"]["spatial_softmax"]}, h)
    out = v["params"]["out"]
    want = np.maximum(np.asarray(kp) @ np.asarray(out["kernel"]) + np.asarray(out["bias"]), 0.0)
    np.testing.assert_allclose(np.asarray(enc.apply(v, rgb, s)), want, rtol=1e-5, atol=1e-6)
    deep = ImageEncoder(mode="early", norm="group", width=16, num_keypoints=4, feature_dim=8)
    assert "layer4_1" in deep.init(KEY, rgb, s)["params"]["trunk"]
    with pytest.raises(ValueError, match="last_stage"):
        ImageEncoder(last_stage="layer2").init(KEY, rgb)
    with pytest.raises(ValueError, match="mid_stage"):
        ImageEncoder(mode="mid", mid_stage="layer3", last_stage="layer3").init(KEY, rgb, s)


def test_encoder_bad_inputs():
    rgb, s = _images(KEY)
    with pytest.raises(ValueError, match="saliency"):
        ImageEncoder(mode="early").init(KEY, rgb)
    with pytest.raises(ValueError, match="rgb must be"):
        ImageEncoder().init(KEY, jnp.zeros((2, 32, 32, 4)))
    with pytest.raises(ValueError, match="mode"):
        ImageEncoder(mode="late").init(KEY, rgb)
    with pytest.raises(ValueError, match="stop_at"):
        ResNet18().init(KEY, jnp.zeros((1, 32, 32, 3)), stop_at="layer5")
    with pytest.raises(ValueError, match="norm"):
        ResNet18(norm="layer").init(KEY, jnp.zeros((1, 32, 32, 3)))


def test_kaiming_saliency_init_draws_the_slice_like_the_rgb_one():
    rgb, s = _images(KEY)
    enc = ImageEncoder(mode="early", width=16, norm="group", saliency_init="kaiming")
    v = enc.init(KEY, rgb, s)
    k = np.asarray(v["params"]["trunk"]["conv1"]["kernel"])  # (7, 7, 4, 16)
    k_rgb = np.asarray(
        ImageEncoder(mode="rgb", width=16, norm="group").init(KEY, rgb)["params"]["trunk"]["conv1"]["kernel"]
    )
    np.testing.assert_array_equal(k[:, :, :3], k_rgb)  # the RGB slice is the RGB trunk's
    # torchvision's kaiming_normal_(fan_out, relu): std sqrt(2 / (7 * 7 * 16))
    assert np.std(k[:, :, 3]) == pytest.approx(np.sqrt(2 / (7 * 7 * 16)), rel=0.1)
    s2 = jax.random.uniform(jax.random.PRNGKey(4), s.shape)
    apply = jax.jit(enc.apply)
    assert not np.allclose(apply(v, rgb, s), apply(v, rgb, s2), atol=1e-4)  # reads S from step 0
    with pytest.raises(ValueError, match="extra_init"):
        ImageEncoder(mode="early", width=16, saliency_init="he").init(KEY, rgb, s)


def test_rgbs_encoder_learns_where_a_saliency_blob_is():
    """Learning, not shapes: the target is the (u, v) of a Gaussian blob in S, which the (black)
    RGB does not show, so the mean prediction's MSE is the variance of U(-1, 1), 1/3. The CPU
    preset's encoder (width-16 GroupNorm trunk, 8 keypoints) with the kaiming-initialized
    saliency slice gets below a tenth of that within 250 Adam steps (session 15: 0.0013 at step
    200; with the zero slice it stayed at 0.34 for 1500 steps,
    bench/raw/2026-12-17-cpu-session15/saliency_learnability.py)."""
    import flax.linen as nn

    size, batch = 45, 32

    class Probe(nn.Module):
        @nn.compact
        def __call__(self, rgb, sal):
            f = ImageEncoder(
                mode="early", norm="group", width=16, num_keypoints=8, feature_dim=16, saliency_init="kaiming"
            )(rgb, sal)
            return nn.Dense(2)(f)

    grid = jnp.arange(size, dtype=jnp.float32)

    def sample(k):
        uv = jax.random.uniform(k, (batch, 2), minval=0.0, maxval=size - 1.0)
        d2 = (grid[None, None, :] - uv[:, 0, None, None]) ** 2 + (grid[None, :, None] - uv[:, 1, None, None]) ** 2
        return jnp.zeros((batch, size, size, 3)), jnp.exp(-d2 / (2 * 3.0**2)), uv / (size - 1) * 2 - 1

    model = Probe()
    rgb, sal, _ = sample(KEY)
    params = model.init(KEY, rgb, sal)["params"]
    tx = optax.adam(1e-3)

    def loss_fn(p, k):
        rgb, sal, uv = sample(k)
        return jnp.mean((model.apply({"params": p}, rgb, sal) - uv) ** 2)

    @jax.jit
    def train(p):
        def body(carry, i):
            p, o = carry
            loss, g = jax.value_and_grad(loss_fn)(p, jax.random.fold_in(KEY, i))
            u, o = tx.update(g, o, p)
            return (optax.apply_updates(p, u), o), loss

        (p, _), losses = jax.lax.scan(body, (p, tx.init(p)), jnp.arange(250))
        return p, losses

    params, losses = train(params)
    test = float(np.mean([loss_fn(params, jax.random.PRNGKey(10**6 + j)) for j in range(4)]))
    print(f"\nblob localisation MSE {test:.4f} (mean prediction 0.333; first steps {float(losses[:10].mean()):.3f})")
    assert test < 1 / 30
