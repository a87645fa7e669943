"""Fusion modules: zero-init equivalences, layouts, pretrained loading, config and input checks.

The registry-wide shape/jit sweep is in test_fusion_registry.py."""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rgbs_fusion_testutil import KEY, TINY  # noqa: E402
from rgbs_fusion_testutil import jit_apply as _apply  # noqa: E402
from rgbs_fusion_testutil import random_obs as _obs  # noqa: E402

from rgbs_jax.models.fusion import (
    REQUIRED_KEYS,
    FusionConfig,
    check_obs,
    example_obs,
    init_fusion,
    make_fusion,
    trainable_mask,
)
from rgbs_jax.models.resnet import zero_init_stem

_CACHE: dict = {}


def _built(name, **kw):
    """(config, model, variables, jitted apply, obs (2, 5), g at obs), built once per module.

    Variables and g come from one jitted ``init_with_output`` on T_o = 5 observations, so each
    fusion costs one compilation plus one per further shape it is applied to; tests share them.
    """
    key = (name, tuple(sorted(kw.items())))
    if key not in _CACHE:
        cfg = FusionConfig(name=name, **{**TINY, **kw})
        model = make_fusion(cfg)
        obs5 = _obs(cfg, 2, 5, seed=1)
        g5, v = jax.jit(lambda o: model.init_with_output({"params": KEY, "dropout": KEY}, o, train=False))(obs5)
        _CACHE[key] = (cfg, model, dict(v), _apply(model), obs5, g5)
    return _CACHE[key]


def test_init_fusion_logs_notice_without_weights(caplog):
    cfg, model, v_ref, _, obs5, _ = _built("vision")
    with caplog.at_level(logging.WARNING):
        v = init_fusion(cfg, KEY, obs5)
    assert "random init" in caplog.text
    for a, b in zip(jax.tree_util.tree_leaves(v), jax.tree_util.tree_leaves(v_ref)):
        np.testing.assert_array_equal(a, b)


def test_init_fusion_loads_pretrained_into_every_trunk(tmp_path, caplog):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "fixtures" / "torchvision_keys.py"
    spec = importlib.util.spec_from_file_location("torchvision_keys", path)
    keys = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(keys)
    sd = keys.random_state_dict(2)
    path = tmp_path / "resnet18.npz"
    np.savez(path, **sd)
    cfg = FusionConfig(name="rgbs_late", num_cameras=1, image_size=(64, 64), pretrained=str(path))
    with caplog.at_level(logging.INFO):
        v = init_fusion(cfg, KEY)
    assert "2 trunk" in caplog.text
    for enc in ("visual_encoder", "saliency_encoder"):
        t = v["params"][enc]["encoder"]["trunk"]
        np.testing.assert_array_equal(
            t["layer3_1"]["conv2"]["kernel"], sd["layer3.1.conv2.weight"].transpose(2, 3, 1, 0)
        )
        np.testing.assert_array_equal(v["batch_stats"][enc]["encoder"]["trunk"]["bn1"]["var"], sd["bn1.running_var"])
    cfg_s = FusionConfig(name="rgbs", num_cameras=1, image_size=(64, 64), pretrained=str(path))
    shapes = jax.eval_shape(lambda o: make_fusion(cfg_s).init(KEY, o, train=False), example_obs(cfg_s))
    assert shapes["params"]["visual_encoder"]["encoder"]["trunk"]["conv1"]["kernel"].shape == (7, 7, 4, 64)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        init_fusion(cfg_s.replace(pretrained=str(tmp_path / "missing.npz")), KEY)


@pytest.mark.parametrize("name", ["rgbs", "rgbs_mid"])
def test_rgbs_variants_equal_vision_at_init(name):
    _, _, v_vis, apply_vis, obs5, g_vis = _built("vision")
    cfg_s, _, v_s, apply_s, _, g_s = _built(name)
    # Same init key: the RGB weights coincide and the saliency path starts at zero.
    np.testing.assert_allclose(g_s, g_vis, atol=1e-5, rtol=1e-5)
    last = {k: x[:, 4:5] for k, x in obs5.items()}
    g_last = apply_vis(v_vis, last, KEY)
    for seed in (3, 4):
        o = dict(last, saliency=_obs(cfg_s, 2, 1, seed)["saliency"])
        np.testing.assert_allclose(apply_s(v_s, o, KEY), g_last, atol=1e-5, rtol=1e-5)
    # Built explicitly from the vision model's weights.
    vis = v_vis["params"]["visual_encoder"]["encoder"]
    if name == "rgbs":
        trunk = jax.tree_util.tree_map(lambda a: a, vis["trunk"])
        trunk["conv1"] = {"kernel": zero_init_stem(vis["trunk"]["conv1"]["kernel"])}
        enc = {**vis, "trunk": trunk}
    else:
        enc = {**vis, "saliency_branch": v_s["params"]["visual_encoder"]["encoder"]["saliency_branch"]}
    v_built = {"params": {"visual_encoder": {"encoder": enc}}, "batch_stats": v_vis["batch_stats"]}
    np.testing.assert_allclose(apply_s(v_built, last, KEY), g_last, atol=1e-5, rtol=1e-5)
    # Once the saliency weights are non-zero, the saliency map matters (the test can fail).
    bumped = jax.tree_util.tree_map(lambda a: a, v_s)
    e = bumped["params"]["visual_encoder"]["encoder"]
    if name == "rgbs":
        e["trunk"]["conv1"]["kernel"] = e["trunk"]["conv1"]["kernel"].at[:, :, 3].set(0.1)
    else:
        e["saliency_branch"]["zero_proj"]["kernel"] = e["saliency_branch"]["zero_proj"]["kernel"] + 0.1
    assert not np.allclose(apply_s(bumped, last, KEY), g_last, atol=1e-4)


def test_saliency_scale_multiplies_the_map_where_it_enters():
    """saliency_scale c on S equals scale 1 on c S (non-zero S weights, so the test can fail), and
    with the zero-init stem the encoder is still the RGB one whatever c."""
    cfg, _, v, apply1, obs5, g0 = _built("rgbs")
    c = 1 / 0.226
    scaled = make_fusion(FusionConfig(name="rgbs", **{**TINY, "saliency_scale": c}))
    apply_c = _apply(scaled)
    obs = {k: x[:, :1] for k, x in obs5.items()}
    np.testing.assert_allclose(apply_c(v, obs, KEY), g0[:, :1], atol=1e-5, rtol=1e-5)
    bumped = jax.tree_util.tree_map(lambda a: a, v)
    e = bumped["params"]["visual_encoder"]["encoder"]
    e["trunk"]["conv1"]["kernel"] = e["trunk"]["conv1"]["kernel"].at[:, :, 3].set(0.1)
    g_c = apply_c(bumped, obs, KEY)
    np.testing.assert_allclose(g_c, apply1(bumped, dict(obs, saliency=obs["saliency"] * c), KEY), atol=1e-5, rtol=1e-5)
    assert not np.allclose(g_c, apply1(bumped, obs, KEY), atol=1e-4)


def test_rgbs_late_uses_saliency():
    cfg, _, v, apply, obs5, _ = _built("rgbs_late")
    obs = {k: x[:, :1] for k, x in obs5.items()}
    g1 = apply(v, obs, KEY)
    g2 = apply(v, dict(obs, saliency=_obs(cfg, 2, 1, 7)["saliency"]), KEY)
    p, c, f = cfg.proprio_dim, cfg.num_cameras, cfg.feature_dim
    np.testing.assert_allclose(g1[..., : p + c * f], g2[..., : p + c * f], atol=1e-6)  # RGB part
    assert not np.allclose(g1[..., p + c * f :], g2[..., p + c * f :])  # saliency part
    np.testing.assert_allclose(g1[..., :p], obs["proprio"], atol=1e-6)


def test_concat_and_film_layout():
    cfg, _, v, apply, obs5, _ = _built("film")
    obs = {k: x[:, :2] for k, x in obs5.items()}
    g = np.asarray(apply(v, obs, KEY))
    p = v["params"]["film_state"]["proj"]
    f = np.asarray(obs["tactile"])
    mish = f * np.tanh(np.log1p(np.exp(f)))
    gb = mish @ np.asarray(p["kernel"]) + np.asarray(p["bias"])
    ref_state = gb[..., :22] * np.asarray(obs["proprio"]) + gb[..., 22:]
    np.testing.assert_allclose(g[..., :22], ref_state, atol=1e-5)
    np.testing.assert_allclose(g[..., -44:], f, atol=1e-6)
    _, _, vc, apply_c, _, _ = _built("concat")
    gc = np.asarray(apply_c(vc, obs, KEY))
    np.testing.assert_allclose(gc[..., :22], obs["proprio"], atol=1e-6)
    np.testing.assert_allclose(gc[..., -44:], f, atol=1e-6)


def test_separate_camera_encoders():
    cfg = FusionConfig(name="vision", share_encoder_across_cameras=False, **TINY)
    v = jax.eval_shape(lambda o: make_fusion(cfg).init(KEY, o, train=False), example_obs(cfg))
    assert set(v["params"]["visual_encoder"]) == {"encoder_0", "encoder_1"}


def test_group_norm_has_no_batch_stats():
    cfg = FusionConfig(name="rgbs", norm="group", **TINY)
    v = jax.eval_shape(lambda o: make_fusion(cfg).init(KEY, o, train=False), example_obs(cfg))
    assert set(v) == {"params"}


def test_trainable_mask_freezes_clip_encoders_only():
    cfg = FusionConfig(name="clip", **TINY)
    v = jax.eval_shape(lambda o: make_fusion(cfg).init(KEY, o, train=False), example_obs(cfg))
    mask = trainable_mask(cfg, v["params"])
    assert not any(jax.tree_util.tree_leaves(mask["vtclip"]))
    cfg_r = FusionConfig(name="rgbs", **TINY)
    vr = jax.eval_shape(lambda o: make_fusion(cfg_r).init(KEY, o, train=False), example_obs(cfg_r))
    assert all(jax.tree_util.tree_leaves(trainable_mask(cfg_r, vr["params"])))


@pytest.mark.parametrize(
    "kwargs,field",
    [
        (dict(name="late"), "name"),
        (dict(norm="layer"), "norm"),
        (dict(image_size=(32, 64)), "image_size"),
        (dict(image_size=(64,)), "image_size"),
        (dict(num_cameras=0), "num_cameras"),
        (dict(feature_dim=-1), "feature_dim"),
        (dict(pretrained="x.npz", norm="group"), "pretrained"),
        (dict(pretrained="x.npz", resnet_width=16), "pretrained"),
        (dict(resnet_width=20), "resnet_width"),
        (dict(temperature=0.0), "temperature"),
        (dict(mid_stage="layer4"), "mid_stage"),
        (dict(last_stage="layer2"), "last_stage"),
        (dict(last_stage="layer3", mid_stage="layer3"), "mid_stage"),
        (dict(attn_dim=130), "attn_dim"),
        (dict(attn_dropout=1.0), "attn_dropout"),
        (dict(saliency_init="he"), "saliency_init"),
        (dict(pretrained="x.npz", saliency_init="kaiming"), "pretrained"),
        (dict(feature_activation="gelu"), "feature_activation"),
        (dict(saliency_scale=0.0), "saliency_scale"),
        (dict(saliency_scale=True), "saliency_scale"),
        (dict(saliency_scale=float("inf")), "saliency_scale"),
    ],
)
def test_config_refuses_bad_values(kwargs, field):
    with pytest.raises(ValueError, match=f"FusionConfig.{field}"):
        FusionConfig(**kwargs)


def test_bad_observations_are_refused():
    cfg = FusionConfig(name="concat", **TINY)
    obs = example_obs(cfg, 2, 1)
    with pytest.raises(ValueError, match="obs\\['tactile'\\]"):
        check_obs(cfg, dict(obs, tactile=jnp.zeros((2, 1, 43))), REQUIRED_KEYS["concat"])
    with pytest.raises(ValueError, match="obs\\['rgb'\\]"):
        check_obs(cfg, dict(obs, rgb=jnp.zeros((2, 1, 2, 64, 64))), REQUIRED_KEYS["concat"])
    with pytest.raises(ValueError, match="needs obs\\['tactile'\\]"):
        check_obs(cfg, {k: obs[k] for k in ("rgb", "proprio")}, REQUIRED_KEYS["concat"])
    with pytest.raises(ValueError, match="\\(B, T_o\\)"):
        check_obs(cfg, dict(obs, proprio=jnp.zeros((2, 3, 22))), REQUIRED_KEYS["concat"])
    with pytest.raises(TypeError, match="floating"):
        check_obs(cfg, dict(obs, rgb=jnp.zeros((2, 1, 2, 64, 64, 3), jnp.uint8)), REQUIRED_KEYS["concat"])
    with pytest.raises(TypeError, match="FusionConfig"):
        make_fusion({"name": "rgbs"})


def test_config_json_round_trip():
    import dataclasses
    import json

    cfg = FusionConfig(name="rgbs_mid", image_size=(96, 128), mid_stage="layer2", pretrained="w.npz")
    back = FusionConfig(**json.loads(json.dumps(dataclasses.asdict(cfg))))
    assert back == cfg and back.image_size == (96, 128)
    assert hash(back) == hash(cfg)  # usable as a static (hashable) module attribute


def _trunk_dir(tmp_path, width=16, seed=5):
    """A trunk checkpoint as `python -m rgbs_jax.pretrain` writes it, with random weights."""
    from rgbs_jax.models.resnet import ResNet18
    from rgbs_jax.pretrain import PretrainConfig, save_trunk

    shapes = jax.eval_shape(ResNet18(in_channels=3, norm="group", width=width).init, KEY, jnp.zeros((1, 61, 61, 3)))
    leaves, tree = jax.tree_util.tree_flatten(dict(shapes)["params"])
    rng = np.random.default_rng(seed)
    trunk = jax.tree_util.tree_unflatten(tree, [0.1 * rng.normal(size=s.shape).astype(np.float32) for s in leaves])
    return save_trunk(tmp_path / "trunk", {"params": {"trunk": trunk}}, PretrainConfig(width=width)), trunk


def test_rgb_init_pretrained_trunk_keeps_rgbs_equal_to_vision(tmp_path, caplog):
    """rgb_init="pretrained:DIR" puts the trunk into the RGB part of every fusion's encoder (the
    vision-only one too) with the saliency stem weights exactly zero, so at init RGB-S's tokens
    equal vision-only's with the same weights for any saliency map."""
    path, trunk = _trunk_dir(tmp_path)
    kw = {**TINY, "num_cameras": 1, "norm": "group", "rgb_init": f"pretrained:{path}"}
    cfg_v, cfg_s = FusionConfig(name="vision", **kw), FusionConfig(name="rgbs", **kw)
    obs = _obs(cfg_s, 2, 1, seed=1)
    with caplog.at_level(logging.INFO):
        v_v = init_fusion(cfg_v, KEY, obs)
        v_s = init_fusion(cfg_s, KEY, obs)
    assert "pretrained trunk" in caplog.text and "1 trunk" in caplog.text
    t_v = v_v["params"]["visual_encoder"]["encoder"]["trunk"]
    t_s = v_s["params"]["visual_encoder"]["encoder"]["trunk"]
    for a, b in zip(jax.tree_util.tree_leaves(t_v), jax.tree_util.tree_leaves(trunk)):
        np.testing.assert_array_equal(a, b)  # the file's weights, not the random init
    np.testing.assert_array_equal(t_s["conv1"]["kernel"][:, :, :3], trunk["conv1"]["kernel"])
    assert np.all(np.asarray(t_s["conv1"]["kernel"][:, :, 3]) == 0)
    apply_v, apply_s = _apply(make_fusion(cfg_v)), _apply(make_fusion(cfg_s))
    g_v = apply_v(v_v, obs, KEY)
    # Once the saliency weights move, the map matters (the check below can fail).
    bumped = jax.tree_util.tree_map(lambda a: a, v_s)
    k = bumped["params"]["visual_encoder"]["encoder"]["trunk"]["conv1"]["kernel"]
    bumped["params"]["visual_encoder"]["encoder"]["trunk"]["conv1"]["kernel"] = k.at[:, :, 3].set(0.1)
    assert not np.allclose(apply_s(bumped, obs, KEY), g_v, atol=1e-4)
    for seed in (3, 4):
        o = dict(obs, saliency=_obs(cfg_s, 2, 1, seed)["saliency"])
        np.testing.assert_allclose(apply_s(v_s, o, KEY), g_v, atol=1e-5, rtol=1e-5)


def test_rgb_init_errors(tmp_path):
    from rgbs_jax.checkpoint import CheckpointError

    path, _ = _trunk_dir(tmp_path)
    kw = {**TINY, "norm": "group"}
    with pytest.raises(ValueError, match="rgb_init"):
        FusionConfig(name="rgbs", rgb_init="imagenet", **kw)
    with pytest.raises(ValueError, match="rgb_init"):
        FusionConfig(name="rgbs", rgb_init="pretrained:", **kw)
    with pytest.raises(ValueError, match="saliency_init"):
        FusionConfig(name="rgbs", rgb_init=f"pretrained:{path}", saliency_init="kaiming", **kw)
    with pytest.raises(ValueError, match="both name trunk weights"):
        FusionConfig(name="rgbs", rgb_init=f"pretrained:{path}", pretrained="x.npz", num_cameras=1, image_size=(64, 64))
    missing = tmp_path / "nothing"
    with pytest.raises(FileNotFoundError, match="python -m rgbs_jax.pretrain --image-size 67 --width 16"):
        init_fusion(FusionConfig(name="vision", rgb_init=f"pretrained:{missing}", **kw), KEY)
    wide = FusionConfig(name="vision", **{**kw, "resnet_width": 32, "rgb_init": f"pretrained:{path}"})
    with pytest.raises(ValueError, match="resnet_width=16"):
        init_fusion(wide, KEY)
    with pytest.raises(ValueError, match="norm='group'"):
        init_fusion(FusionConfig(name="vision", **{**TINY, "rgb_init": f"pretrained:{path}"}), KEY)
    with open(path / "trunk.safetensors", "r+b") as f:  # one flipped byte in the weights
        f.seek(-3, 2)
        b = f.read(1)
        f.seek(-3, 2)
        f.write(bytes([b[0] ^ 1]))
    with pytest.raises(CheckpointError, match="trunk.safetensors"):
        init_fusion(FusionConfig(name="vision", rgb_init=f"pretrained:{path}", **kw), KEY)
