"""bfloat16 mixed precision (`rgbs_jax.models.precision`): same parameters, float32 master weights
and gradients, results close to float32, and bfloat16-stored inference weights that give exactly
the actions of the bfloat16 forward pass of the float32 weights."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.models import fusion as F
from rgbs_jax.models import precision
from rgbs_jax.policy import Policy, tiny_config


@pytest.fixture(scope="module")
def setup():
    pc32 = tiny_config("dp", "rgbs")
    pc16 = pc32.with_dtype("bfloat16")
    obs = F.example_obs(pc32.fusion, batch=4, obs_steps=pc32.obs_horizon)
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    obs = dict(
        obs,
        rgb=jax.random.uniform(k[0], obs["rgb"].shape),
        saliency=jax.random.uniform(k[1], obs["saliency"].shape),
        proprio=jax.random.normal(k[2], obs["proprio"].shape),
    )
    actions = jnp.tanh(jax.random.normal(k[3], (4, pc32.action_horizon, pc32.action_dim)))
    v32 = Policy(pc32).init(jax.random.PRNGKey(1), obs)
    return pc32, pc16, obs, actions, v32


def test_dtype_is_validated_and_recorded():
    pc = tiny_config("dp", "rgbs")
    assert pc.dtype == "float32"
    pc16 = pc.with_dtype("bfloat16")
    assert pc16.dtype == pc16.fusion.dtype == pc16.head_config.dtype == "bfloat16"
    assert type(pc16).from_dict(pc16.to_dict()) == pc16
    with pytest.raises(ValueError, match="dtype"):
        pc.with_dtype("float16")
    with pytest.raises(ValueError, match="FusionConfig.dtype"):
        pc.fusion.replace(dtype="fp8")
    # heads without a dtype field (ACT) keep float32; the fusion's trunk still switches
    act = tiny_config("act", "rgbs").with_dtype("bfloat16")
    assert act.fusion.dtype == "bfloat16" and not hasattr(act.head_config, "dtype")


def test_same_parameters_float32_master_weights(setup):
    pc32, pc16, obs, _, v32 = setup
    v16 = Policy(pc16).init(jax.random.PRNGKey(1), obs)
    flat32, flat16 = jax.tree_util.tree_leaves_with_path(v32), jax.tree_util.tree_leaves_with_path(v16)
    assert [p for p, _ in flat32] == [p for p, _ in flat16]
    for (_, a), (_, b) in zip(flat32, flat16):
        assert b.dtype == a.dtype == jnp.float32
        np.testing.assert_array_equal(a, b)


def test_loss_and_gradients_close_to_float32(setup):
    pc32, pc16, obs, actions, v32 = setup
    batch = {"obs": obs, "action": actions}
    grads = {}
    for name, pc in (("f32", pc32), ("bf16", pc16)):
        pol = Policy(pc)

        def loss_fn(params, pol=pol):
            return pol.compute_loss(pol.with_params(v32, params), batch, jax.random.PRNGKey(2))[0]

        loss, g = jax.jit(jax.value_and_grad(loss_fn))(Policy.params_of(v32))
        grads[name] = (float(loss), g)
    (l32, g32), (l16, g16) = grads["f32"], grads["bf16"]
    assert np.isfinite(l16) and abs(l16 - l32) <= 0.05 * abs(l32)
    for b in jax.tree_util.tree_leaves(g16):
        assert b.dtype == jnp.float32  # the gradient of a float32 master weight
    a = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(g32)])
    b = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(g16)])
    cos = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    assert cos > 0.99, cos


def test_bf16_compute_really_happens(setup):
    """The U-Net and the ResNet compute in bfloat16: their convolutions take bfloat16 operands
    (all but the spatial softmax's 1x1 keypoint convolution, kept in float32)."""
    _, pc16, obs, actions, v32 = setup
    pol = Policy(pc16)
    hlo = (
        jax.jit(lambda v: pol.compute_loss(v, {"obs": obs, "action": actions}, jax.random.PRNGKey(2))[0])
        .lower(v32)
        .as_text()
    )
    convs = [ln for ln in hlo.splitlines() if "stablehlo.convolution" in ln]
    f32 = [ln for ln in convs if "bf16" not in ln]
    assert len(convs) > 20 and len(f32) == 1, f32
    assert f"x{pc16.fusion.num_keypoints}xf32>" in f32[0]


def test_inference_variables_cast_once_same_actions(setup):
    _, pc16, obs, _, v32 = setup
    pol = Policy(pc16.with_sampler("ddim", 5))
    vi = pol.inference_variables(v32)
    head = jax.tree_util.tree_leaves_with_path(vi["head"]["params"])
    norm = lambda p: "GroupNorm" in p[-2].key  # noqa: E731
    assert {x.dtype for p, x in head if not norm(p)} == {jnp.dtype(jnp.bfloat16)}
    assert {x.dtype for p, x in head if norm(p)} == {jnp.dtype(jnp.float32)}
    assert {x.dtype for x in jax.tree_util.tree_leaves(vi["fusion"])} == {jnp.dtype(jnp.float32)}
    cast_bytes = sum(x.size * x.dtype.itemsize for p, x in head if not norm(p))
    assert cast_bytes > 0.95 * sum(x.size * x.dtype.itemsize for _, x in head)
    key = jax.random.PRNGKey(5)
    act_cast = jax.jit(pol.predict_action_chunk)(vi, obs, key)
    act_master = jax.jit(pol.predict_action_chunk)(v32, obs, key)
    assert act_cast.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(act_cast), np.asarray(act_master))
    # float32 configs are left alone
    assert Policy(tiny_config("dp", "rgbs")).inference_variables(v32) is v32


def test_cast_layer_weights_leaves_norms_and_integers():
    tree = {
        "Dense_0": {"kernel": jnp.ones((2, 3)), "bias": jnp.ones(3)},
        "n": jnp.arange(3),
        "GroupNorm_0": {"scale": jnp.ones(3), "bias": jnp.zeros(3)},
    }
    out = precision.cast_layer_weights(tree, "bfloat16")
    assert out["Dense_0"]["kernel"].dtype == out["Dense_0"]["bias"].dtype == jnp.bfloat16
    assert out["GroupNorm_0"]["scale"].dtype == out["GroupNorm_0"]["bias"].dtype == jnp.float32
    assert out["n"].dtype == tree["n"].dtype


# -- int8 weights (DiffusionConfig.inference_weights = "int8") ---------------------------------


def test_quantize_kernel_matches_a_numpy_reference():
    rs = np.random.default_rng(0)
    k = rs.normal(0, 0.05, (5, 12, 7)).astype(np.float32)
    k[..., 3] = 0.0  # an all-zero output channel
    q, s = precision.quantize_kernel(jnp.asarray(k))
    amax = np.abs(k).max(axis=(0, 1))
    s_ref = np.where(amax > 0, amax / 127, 1.0)
    q_ref = np.clip(np.rint(k / s_ref), -127, 127)
    assert q.dtype == jnp.int8 and s.dtype == jnp.float32 and s.shape == (7,)
    np.testing.assert_allclose(np.asarray(s), s_ref, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(q), q_ref)
    assert np.abs(np.asarray(q)).max() == 127 and not np.asarray(q)[..., 3].any()
    err = np.abs(np.asarray(q, np.float32) * np.asarray(s) - k)
    assert (err <= np.asarray(s) / 2 + 1e-7).all()


@pytest.mark.parametrize("layer", ["conv_xla", "conv_patches", "dense", "conv_transpose"])
def test_int8_layers_equal_the_float_layer_with_the_dequantized_weights(layer):
    """A layer given int8 params (kernel, scale, bias / scale) computes the float layer of the
    dequantized weights q * s, b: the same function up to float32 rounding."""
    from rgbs_jax.models.conv import Conv, ConvPatches, ConvTranspose, Dense

    mod, shape = {
        "conv_xla": (Conv(6, (5,), padding=((2, 2),)), (2, 8, 4)),
        "conv_patches": (ConvPatches(6, (3,), strides=(2,), padding=((1, 1),)), (2, 8, 4)),
        "dense": (Dense(6), (3, 4)),
        "conv_transpose": (ConvTranspose(6, (4,), strides=(2,), padding=((2, 2),)), (2, 4, 4)),
    }[layer]
    x = jax.random.normal(jax.random.PRNGKey(0), shape)
    p = mod.init(jax.random.PRNGKey(1), x)["params"]
    p = dict(p, bias=jax.random.normal(jax.random.PRNGKey(2), p["bias"].shape))
    pq = precision.quantize_layer_weights(p, "float32", min_weights=0)
    assert pq["kernel"].dtype == jnp.int8 and precision.QUANT_SCALE in pq
    small = precision.quantize_layer_weights(p, "bfloat16")  # under QUANT_MIN_WEIGHTS: only cast
    assert small["kernel"].dtype == jnp.bfloat16 and precision.QUANT_SCALE not in small
    y_q = mod.apply({"params": pq}, x)
    y_deq = mod.apply({"params": precision.dequantize_layer(pq)}, x)
    y_f = mod.apply({"params": p}, x)
    np.testing.assert_allclose(np.asarray(y_q), np.asarray(y_deq), rtol=1e-5, atol=1e-5)
    assert 0 < float(jnp.abs(y_q - y_f).max()) < 0.05 * float(jnp.abs(y_f).max())
    # float params: no scale, the flax layer exactly
    assert precision.QUANT_SCALE not in mod.init(jax.random.PRNGKey(1), x)["params"]


def _dequantized_head(params):
    """Every int8 layer of the nested dicts as float32 q * s, b (`precision.dequantize_layer`)."""
    if not isinstance(params, dict):
        return params
    if precision.QUANT_SCALE in params:
        return dict(precision.dequantize_layer(params))
    return {k: _dequantized_head(v) for k, v in params.items()}


@pytest.mark.parametrize("hoist", [False, True])
def test_int8_inference_weights(setup, hoist):
    """The U-Net's kernels in int8 (a quarter of the float32 bytes, all but the layers under
    QUANT_MIN_WEIGHTS; fusion, norms untouched): the
    actions equal the float32 policy's with the dequantized weights up to float rounding, and stay
    within the quantization error of the float32 weights' actions for the same noise."""
    import dataclasses

    pc32, _, obs, _, v32 = setup
    base = pc32.with_sampler("ddim", 5).replace(
        head_config=dataclasses.replace(pc32.with_sampler("ddim", 5).head_config, hoist_conditioning=hoist)
    )
    pq = base.replace(head_config=dataclasses.replace(base.head_config, inference_weights="int8"))
    assert type(pq).from_dict(pq.to_dict()) == pq
    pol = Policy(pq)
    vq = pol.inference_variables(v32)
    head = jax.tree_util.tree_leaves_with_path(vq["head"]["params"])
    kernels = [x for p, x in head if p[-1].key == "kernel"]
    big = [x for x in kernels if x.size >= precision.QUANT_MIN_WEIGHTS]
    assert big and {x.dtype for x in big} == {jnp.dtype(jnp.int8)}
    assert {x.dtype for x in kernels if x.size < precision.QUANT_MIN_WEIGHTS} == {jnp.dtype(jnp.float32)}
    assert {x.dtype for p, x in head if p[-1].key == precision.QUANT_SCALE} == {jnp.dtype(jnp.float32)}
    assert "kernel_scale" not in vq["head"]["params"]["final_conv"]  # the output layer stays float
    assert jax.tree_util.tree_all(jax.tree_util.tree_map(lambda a, b: a is b, vq["fusion"], v32["fusion"]))
    nbytes = lambda tree: sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(tree))  # noqa: E731
    n_scale = sum(x.size for p, x in head if p[-1].key == precision.QUANT_SCALE)
    # 1 byte instead of 4 per int8 weight, plus a float32 scale per output channel
    assert nbytes(vq["head"]) == nbytes(v32["head"]) - 3 * sum(x.size for x in big) + 4 * n_scale
    key = jax.random.PRNGKey(5)
    act_q = np.asarray(jax.jit(pol.predict_action_chunk)(vq, obs, key))
    deq = Policy.with_params(v32, {"fusion": v32["fusion"]["params"], "head": _dequantized_head(vq["head"]["params"])})
    act_deq = np.asarray(jax.jit(Policy(base).predict_action_chunk)(deq, obs, key))
    act_32 = np.asarray(jax.jit(Policy(base).predict_action_chunk)(v32, obs, key))
    np.testing.assert_allclose(act_q, act_deq, atol=1e-4)
    err = np.abs(act_q - act_32)
    assert 0 < err.mean() < 0.05 and err.max() < 0.25, (err.mean(), err.max())


def test_int8_inference_weights_is_validated():
    import dataclasses

    pc = tiny_config("dp", "rgbs")
    with pytest.raises(ValueError, match="DiffusionConfig.inference_weights.*'fp4'"):
        dataclasses.replace(pc.head_config, inference_weights="fp4")
