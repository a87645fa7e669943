"""rgbs_jax.export: manifest contents, argument checks, weights flattening, and the CLI on a real
training checkpoint (`rgbs_jax.checkpoint`), loaded back by the runtime."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.robot import constants as rc


def _random_variables(policy, image_size, obs_horizon, seed=0):
    """Variables with the init's structure, all weights random and non-zero (no eager init)."""
    T, S = obs_horizon, image_size
    example = {
        "rgb": jnp.zeros((1, T, 2, S, S, 3)),
        "saliency": jnp.zeros((1, T, 2, S, S)),
        "proprio": jnp.zeros((1, T, 22)),
        "tactile": jnp.zeros((1, T, 44)),
    }
    shapes = jax.eval_shape(policy.init, jax.random.PRNGKey(0), example)
    flat, tree = jax.tree_util.tree_flatten_with_path(shapes)
    keys = jax.random.split(jax.random.PRNGKey(seed + 1), len(flat))
    leaves = [
        0.2 * jax.random.normal(k, x.shape, x.dtype) + ("scale" in jax.tree_util.keystr(p))
        for (p, x), k in zip(flat, keys)
    ]
    return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(shapes), leaves)


def _normalizer():
    from rgbs_jax.data.normalizer import fit_normalizer

    rs = np.random.default_rng(0)
    return fit_normalizer(
        {
            "proprio": rs.normal(0, 0.5, (50, 22)).astype(np.float32),
            "action": rs.normal(0, 0.5, (50, 22)).astype(np.float32),
            "tactile": rs.uniform(0, 3, (50, 44)).astype(np.float32),
        }
    )


@pytest.fixture(scope="module")
def model_and_chain():
    from envs.tasks import get_task
    from rgbs_jax.kinematics import KinematicChain
    from rgbs_jax.sim.model import load_model

    m = load_model(get_task("cube_push"))
    return m, KinematicChain.from_mujoco(m)


@pytest.fixture(scope="module")
def small_export(model_and_chain, tmp_path_factory):
    from rgbs_jax.export import export_policy
    from rgbs_jax.policy import Policy, tiny_config
    from rgbs_jax.saliency.config import SaliencyConfig

    _, chain = model_and_chain
    pc = tiny_config("bc_mlp", "concat")
    policy = Policy(pc)
    variables = _random_variables(policy, 64, pc.obs_horizon)
    path = tmp_path_factory.mktemp("exp") / "bc.rgbs"
    m = export_policy(
        pc,
        variables,
        _normalizer(),
        task="cube_push",
        saliency_config=SaliencyConfig(sigma_min=3.0, sigma_max=9.0),
        image_size=64,
        camera_names=("front", "side"),
        kinematic_chain=chain,
        out_path=path,
        extra={"note": "test"},
    )
    return path, m, pc, variables


def test_manifest_contents(small_export, model_and_chain):
    from rgbs_jax.runtime import artifact as art

    path, m, pc, variables = small_export
    mj, _ = model_and_chain
    m2, members = art.read_artifact(path)
    assert m2 == m
    assert (m["format"], m["schema_version"]) == (art.ARTIFACT_FORMAT, art.SCHEMA_VERSION)
    assert (m["task"], m["head"], m["fusion"]) == ("cube_push", "bc_mlp", "concat")
    assert m["image_size"] == m["policy_image_size"] == 64 and m["camera_names"] == ["front", "side"]
    assert (m["obs_horizon"], m["action_horizon"], m["n_action_steps"]) == (1, 1, 1)
    assert m["sampler"]["name"] == "deterministic" and m["control_hz"] == 20.0
    assert m["note"] == "test" and m["platforms"] == ["cpu", "cuda"] and m["joint_ranges"] is None
    # the 44 nodes, against MuJoCo's own site tables
    assert [n["name"] for n in m["tactile_nodes"]] == list(rc.TACTILE_NODE_NAMES)
    for n in m["tactile_nodes"]:
        sid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, n["name"])
        assert n["link"] == mj.body(int(mj.site_bodyid[sid])).name
        np.testing.assert_allclose(n["offset"], mj.site_pos[sid], atol=1e-7)
    assert m["saliency"]["force"]["sigma_min"] == 3.0 and m["saliency"]["force"]["sigma_max"] == 9.0
    assert m["saliency"]["constant"]["sigma_min"] == m["saliency"]["constant"]["sigma_max"] == 3.0
    np.testing.assert_allclose(m["world_from_base"], np.eye(4), atol=1e-7)
    # weights are inputs: params.npz holds them, the StableHLO stays small
    arrays = art.load_npz(members[art.PARAMS])
    from rgbs_jax.export import flatten_variables

    flat = flatten_variables(variables)
    assert set(flat) == {k for k in arrays if k.startswith("params/")}
    for k, v in flat.items():
        np.testing.assert_array_equal(arrays[k], v)
    assert {"norm/proprio/scale", "norm/action/offset", "norm/tactile/scale"} <= set(arrays)
    for v in m["variants"]:
        exp = jax.export.deserialize(bytearray(members[art.function_member(v)]))
        assert exp.platforms == ("cpu", "cuda")
        assert len(members[art.function_member(v)]) < len(members[art.PARAMS])
        assert "custom_call" not in exp.mlir_module()
        obs_avals = {tuple(a.shape) for a in exp.in_avals}
        assert (1, 2, 64, 64, 3) in obs_avals and (2,) in obs_avals
        # streaming (concat conditions step by step): the per-step encoder of one observation
        step = jax.export.deserialize(bytearray(members[art.step_member(v)]))
        assert (2, 64, 64, 3) in {tuple(a.shape) for a in step.in_avals}
        (w_step, *_), _ = jax.tree_util.tree_unflatten(step.in_tree, step.in_avals)
        assert w_step and all(k.startswith("params/fusion/") for k in w_step)  # only what it reads
    from rgbs_jax.models.fusion import cond_dim

    assert m["streaming"]["step_obs"]["rgb"] == {"shape": [2, 64, 64, 3], "dtype": "uint8"}
    assert m["streaming"]["cond"]["g"]["shape"] == [1, cond_dim(pc.fusion)]
    act = jax.export.deserialize(bytearray(members[art.ACT_MEMBER]))
    assert {(1, cond_dim(pc.fusion)), (1, 22), (2,)} <= {tuple(a.shape) for a in act.in_avals}
    (w_act, *_), _ = jax.tree_util.tree_unflatten(act.in_tree, act.in_avals)
    assert set(w_act) | set(w_step) == set(flat) and all(k.startswith("params/head/") for k in w_act)
    assert not [f for f in os.listdir(path.parent) if f.startswith(".tmp")]


def test_bad_arguments_refused(model_and_chain, tmp_path):
    from rgbs_jax.export import export_policy
    from rgbs_jax.policy import tiny_config
    from rgbs_jax.saliency.config import SaliencyConfig

    _, chain = model_and_chain
    pc = tiny_config("bc_mlp", "concat")
    kw = dict(
        task="cube_push",
        saliency_config=SaliencyConfig(),
        image_size=64,
        camera_names=("front", "side"),
        kinematic_chain=chain,
        out_path=tmp_path / "x.rgbs",
    )
    nz = _normalizer()
    cases = [
        (dict(task="fold_laundry"), "task must be one of"),
        (dict(camera_names=("front",)), r"camera_names must be 2 distinct names"),
        (dict(image_size=72), r"image_size=72 .* gives policy images \(72, 72\), but the fusion expects \(64, 64\)"),
        (dict(platforms=("cpu", "tpu")), "platforms must be a non-empty subset"),
        (dict(variants=("blurry",)), "variants must be a non-empty subset"),
        (dict(sampler="ddim"), "apply to the diffusion head only"),
        (dict(constant_sigma=-1.0), "constant_sigma must be a finite number > 0"),
        (dict(joint_ranges=np.zeros((22, 2))), "joint_ranges must be finite"),
        (dict(streaming="yes"), "streaming must be True, False or None"),
    ]
    for over, match in cases:
        with pytest.raises(ValueError, match=match):
            export_policy(pc, {}, nz, **{**kw, **over})
    with pytest.raises(ValueError, match="'clip' conditions on a window of steps"):
        export_policy(tiny_config("bc_mlp", "clip"), {}, nz, **kw, streaming=True)
    from rgbs_jax.data.normalizer import fit_normalizer

    partial = fit_normalizer(
        {"proprio": np.zeros((3, 22), np.float32), "action": np.zeros((3, 22), np.float32)}, keys=("proprio", "action")
    )
    with pytest.raises(ValueError, match="normalizer lacks key 'tactile'"):
        export_policy(pc, {"fusion": {}, "head": {}}, partial, **kw)
    assert not os.listdir(tmp_path)


def test_flatten_round_trip_and_bad_keys():
    from rgbs_jax.export import flatten_variables, unflatten_weights

    v = {"fusion": {"params": {"a": np.ones(2), "b": {"c": np.zeros((1, 3))}}}, "head": {"params": {"w": np.ones(1)}}}
    flat = flatten_variables(v)
    assert sorted(flat) == ["params/fusion/params/a", "params/fusion/params/b/c", "params/head/params/w"]
    back = unflatten_weights({**flat, "norm/x/scale": np.ones(1)})
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(v)
    with pytest.raises(ValueError, match="without '/'"):
        flatten_variables({"a/b": np.ones(1)})


def test_cli_exports_a_training_checkpoint(tmp_path, model_and_chain):
    """Integration: rgbs_jax.checkpoint.save -> python -m rgbs_jax.export -> runtime.infer equals
    the training code path (FK, saliency_from_contacts, eval centre crop, normalizer, policy)."""
    from rgbs_jax import checkpoint, export, kinematics
    from rgbs_jax.config import load_config
    from rgbs_jax.data.augment import augment_images
    from rgbs_jax.policy import Policy
    from rgbs_jax.runtime import RuntimePolicy
    from rgbs_jax.saliency.camera import mujoco_camera_params
    from rgbs_jax.saliency.contacts import saliency_from_contacts

    cfg = load_config("cpu", sets=[f"runs_dir={tmp_path}", "name=cli", "task=cube_push"])
    pc = cfg.policy_config
    S = cfg.data.image_size
    s = pc.fusion.image_size[0]  # the 0.95 centre crop of S
    policy = Policy(pc)
    variables = _random_variables(policy, s, pc.obs_horizon, seed=5)
    nz = _normalizer()
    mgr = checkpoint.manager(cfg.run_dir)
    checkpoint.save(mgr, 7, {"step": np.int32(7)}, variables, cfg.to_dict(), nz.to_dict(), loss=0.5)
    out = tmp_path / "policy.rgbs"
    assert export.main(["--checkpoint", cfg.run_dir, "--out", str(out), "--platforms", "cpu"]) == 0
    from rgbs_jax.runtime import read_artifact

    m, _ = read_artifact(out)
    assert m["checkpoint"]["step"] == 7 and m["task"] == "cube_push" and m["platforms"] == ["cpu"]
    from rgbs_jax.sim.model import joint_ranges

    np.testing.assert_allclose(m["joint_ranges"], joint_ranges(model_and_chain[0]), atol=1e-6)
    assert m["sampler"] == {
        "name": cfg.eval.sampler,
        "num_inference_steps": cfg.eval.num_inference_steps,
        "num_train_timesteps": pc.head_config.num_train_timesteps,
    }
    assert (m["image_size"], m["policy_image_size"]) == (S, s)

    # model-unit inputs; cameras of the S x S sim image (calibration = the sim's own camera)
    mj, chain = model_and_chain
    d = mujoco.MjData(mj)
    mujoco.mj_forward(mj, d)
    cams = mujoco_camera_params(d.cam_xpos.copy(), d.cam_xmat.copy(), mj.cam_fovy.copy(), width=S, height=S)
    calib = {"cameras": {}}
    for i, n in enumerate(("front", "side")):
        K = np.asarray(cams.K[i], np.float64)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = np.asarray(cams.R[i]), np.asarray(cams.t[i])
        calib["cameras"][n] = {
            "intrinsics": {
                "width": S,
                "height": S,
                "ppx": K[0, 2],
                "ppy": K[1, 2],
                "fx": K[0, 0],
                "fy": K[1, 1],
                "model": "none",
                "coeffs": [0] * 5,
            },
            "Tc_c2b": T.tolist(),
        }
    rt = RuntimePolicy(out, calib, saliency_width="force")
    rs = np.random.default_rng(2)
    T_o = pc.obs_horizon
    q = np.asarray(np.tile(np.r_[rc.ARM_HOME, np.full(16, 0.2)], (T_o, 1)) + rs.normal(0, 0.02, (T_o, 22)), np.float32)
    tac = rs.uniform(0.0, 3.0, (T_o, 44)).astype(np.float32)
    rgb = rs.integers(0, 256, (T_o, 2, S, S, 3), dtype=np.uint8)
    key = jax.random.PRNGKey(11)
    got = rt.infer(rgb, q, tac, np.asarray(key))

    sal = jnp.stack(
        [
            saliency_from_contacts(
                kinematics.tactile_node_positions(chain, q[t]), tac[t], cams, cfg.saliency, image_size=S
            )
            for t in range(T_o)
        ]
    )
    rgb_f, sal = augment_images(key, jnp.asarray(rgb, jnp.float32) / 255, sal, cfg.data.augment_config(), train=False)
    pc_eval = pc.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps)
    obs = {
        "rgb": rgb_f[None],
        "saliency": sal[None],
        "proprio": nz.normalize("proprio", q)[None],
        "tactile": nz.normalize("tactile", tac)[None],
    }
    want = nz.unnormalize("action", jax.jit(Policy(pc_eval).predict_action_chunk)(variables, obs, key)[0])
    assert float(sal.max()) > 0.1
    np.testing.assert_allclose(got["saliency"], np.asarray(sal), atol=2e-4)
    np.testing.assert_allclose(got["action"], np.asarray(want), atol=2e-4, rtol=1e-4)
    assert got["action"].shape == (pc.n_action_steps, 22)


def _export_tiny_dp(chain, tmp_path, **kw):
    """The tiny DP (DDIM-3) with random weights exported to tmp_path/dp.rgbs (CPU, the force
    variant) with the export options `kw`: (policy config, variables, saliency config, manifest)."""
    from rgbs_jax import export as E
    from rgbs_jax.policy import Policy, tiny_config
    from rgbs_jax.saliency.config import SaliencyConfig

    pc = tiny_config("dp", "rgbs").with_sampler("ddim", 3)
    variables = _random_variables(Policy(pc), 64, pc.obs_horizon)
    sal = SaliencyConfig()
    m = E.export_policy(
        pc,
        variables,
        _normalizer(),
        task="cube_push",
        saliency_config=sal,
        image_size=64,
        camera_names=("front", "side"),
        kinematic_chain=chain,
        out_path=tmp_path / "dp.rgbs",
        platforms=("cpu",),
        variants=("force",),
        **kw,
    )
    return pc, variables, sal, m


def _robot_obs(rs, T: int) -> dict:
    """A random runtime observation of T steps: 2 cameras of 64 px with their calibration."""
    return {
        "rgb": rs.integers(0, 256, (T, 2, 64, 64, 3), dtype=np.uint8),
        "joints": rs.normal(0, 0.3, (T, 22)).astype(np.float32),
        "tactile": rs.uniform(0, 2, (T, 44)).astype(np.float32),
        "K": np.stack([np.array([[70.0, 0, 31.5], [0, 70.0, 31.5], [0, 0, 1]], np.float32)] * 2),
        "R": np.stack([np.eye(3, dtype=np.float32)] * 2),
        "t": np.array([[0, 0, 1.0], [0.05, 0, 1.0]], np.float32),
    }


def test_bfloat16_export_takes_bf16_layer_weights(model_and_chain, tmp_path):
    """--dtype bfloat16 --conv1d patches: params.npz keeps the float32 weights, the function takes
    the U-Net's layer weights in bfloat16 (the runtime casts once at load), and the exported step
    gives the in-process bfloat16 policy's actions for the same key."""
    from rgbs_jax import export as E
    from rgbs_jax.data.augment import AugmentConfig
    from rgbs_jax.policy import Policy
    from rgbs_jax.runtime import artifact as art
    from rgbs_jax.runtime.policy import _as_input_dtypes

    _, chain = model_and_chain
    pc, variables, sal, m = _export_tiny_dp(chain, tmp_path, dtype="bfloat16", conv1d="patches")
    assert m["policy_config"]["head_config"]["dtype"] == "bfloat16"
    assert m["policy_config"]["head_config"]["conv1d"] == "patches"
    _, members = art.read_artifact(tmp_path / "dp.rgbs")
    arrays = art.load_npz(members[art.PARAMS])
    flat = E.flatten_variables(variables)
    for k, v in flat.items():  # stored losslessly, in numpy's own float32
        assert arrays[k].dtype == np.float32
        np.testing.assert_array_equal(arrays[k], v)
    exp = jax.export.deserialize(bytearray(members[art.function_member("force")]))
    weights = _as_input_dtypes(exp, {k: v for k, v in arrays.items() if k.startswith("params/")})
    bf16 = {k for k, v in weights.items() if v.dtype == jnp.bfloat16}
    assert bf16 and all(k.startswith("params/head/") for k in bf16)
    assert not any("GroupNorm" in k for k in bf16)
    norm = {k: v for k, v in arrays.items() if k.startswith("norm/")}
    obs = _robot_obs(np.random.default_rng(1), pc.obs_horizon)
    key = np.asarray(jax.random.key_data(jax.random.key(4, impl="threefry2x32")))
    out = exp.call(weights, norm, obs, key)
    pc16 = pc.with_dtype("bfloat16").replace(
        head_config=__import__("dataclasses").replace(pc.with_dtype("bfloat16").head_config, conv1d="patches")
    )
    pol16 = Policy(pc16)
    fn = E.make_inference_fn(pol16, chain=chain, saliency_config=sal, image_size=64, augment=AugmentConfig(kind="none"))
    ref = jax.jit(fn)(E.flatten_variables(pol16.inference_variables(variables)), norm, obs, key)
    np.testing.assert_allclose(np.asarray(out["action"]), np.asarray(ref["action"]), atol=1e-5)


def test_int8_export_stores_what_its_function_takes(model_and_chain, tmp_path):
    """--int8-weights: params.npz holds the U-Net's int8 kernels and their scales (the fusion's
    float32 weights as trained), the runtime's load casts nothing else, and the exported step
    gives the in-process int8 policy's actions; a non-diffusion head is refused."""
    import dataclasses

    from rgbs_jax import export as E
    from rgbs_jax.data.augment import AugmentConfig
    from rgbs_jax.models import precision
    from rgbs_jax.policy import Policy, tiny_config
    from rgbs_jax.runtime import artifact as art
    from rgbs_jax.runtime.policy import _as_input_dtypes

    _, chain = model_and_chain
    pc, variables, sal, m = _export_tiny_dp(chain, tmp_path, inference_weights="int8")
    assert m["policy_config"]["head_config"]["inference_weights"] == "int8"
    _, members = art.read_artifact(tmp_path / "dp.rgbs")
    arrays = art.load_npz(members[art.PARAMS])
    flat = E.flatten_variables(variables)
    int8 = {k for k, v in arrays.items() if v.dtype == np.int8}
    assert int8 and all(k.startswith("params/head/") and k.endswith("/kernel") for k in int8)
    scales = {k for k in arrays if k.endswith("/" + precision.QUANT_SCALE)}
    assert {k.rsplit("/", 1)[0] for k in scales} == {k.rsplit("/", 1)[0] for k in int8}
    for k, v in flat.items():
        if k.startswith("params/fusion/"):
            np.testing.assert_array_equal(arrays[k], v)
    head_bytes = lambda d: sum(v.nbytes for k, v in d.items() if k.startswith("params/head/"))  # noqa: E731
    # 1 byte instead of 4 per int8 weight, plus a float32 scale per output channel
    assert head_bytes(arrays) == head_bytes(flat) - 3 * sum(arrays[k].size for k in int8) + 4 * sum(
        arrays[k].size for k in scales
    )
    exp = jax.export.deserialize(bytearray(members[art.function_member("force")]))
    weights = _as_input_dtypes(exp, {k: v for k, v in arrays.items() if k.startswith("params/")})
    norm = {k: v for k, v in arrays.items() if k.startswith("norm/")}
    obs = _robot_obs(np.random.default_rng(3), pc.obs_horizon)
    key = np.asarray(jax.random.key_data(jax.random.key(4, impl="threefry2x32")))
    out = exp.call(weights, norm, obs, key)
    pq = pc.replace(head_config=dataclasses.replace(pc.head_config, inference_weights="int8"))
    pol = Policy(pq)
    fn = E.make_inference_fn(pol, chain=chain, saliency_config=sal, image_size=64, augment=AugmentConfig(kind="none"))
    ref = jax.jit(fn)(E.flatten_variables(pol.inference_variables(variables)), norm, obs, key)
    np.testing.assert_allclose(np.asarray(out["action"]), np.asarray(ref["action"]), atol=1e-5)
    # the streaming sampler takes the head's int8 weights from the same params.npz
    act = jax.export.deserialize(bytearray(members[art.ACT_MEMBER]))
    part = _as_input_dtypes(act, weights, subset=True)
    assert {k for k, v in part.items() if v.dtype == np.int8} == int8
    with pytest.raises(ValueError, match="diffusion head only"):
        E.export_policy(
            tiny_config("act", "rgbs"),
            variables,
            _normalizer(),
            task="cube_push",
            saliency_config=sal,
            image_size=64,
            camera_names=("front", "side"),
            kinematic_chain=chain,
            out_path=tmp_path / "act.rgbs",
            platforms=("cpu",),
            inference_weights="int8",
        )


def test_hoisted_conditioning_export_gives_the_in_loop_actions(model_and_chain, tmp_path):
    """--hoist-conditioning: the exported step (FiLM projections once per chunk) gives the actions
    of the in-process policy that computes them every denoising step, for the same key."""
    from rgbs_jax import export as E
    from rgbs_jax.data.augment import AugmentConfig
    from rgbs_jax.policy import Policy, tiny_config
    from rgbs_jax.runtime import artifact as art

    _, chain = model_and_chain
    pc, variables, sal, m = _export_tiny_dp(chain, tmp_path, hoist_conditioning=True)
    assert m["policy_config"]["head_config"]["hoist_conditioning"] is True
    _, members = art.read_artifact(tmp_path / "dp.rgbs")
    arrays = art.load_npz(members[art.PARAMS])
    exp = jax.export.deserialize(bytearray(members[art.function_member("force")]))
    weights = {k: v for k, v in arrays.items() if k.startswith("params/")}
    norm = {k: v for k, v in arrays.items() if k.startswith("norm/")}
    obs = _robot_obs(np.random.default_rng(2), pc.obs_horizon)
    key = np.asarray(jax.random.key_data(jax.random.key(4, impl="threefry2x32")))
    out = exp.call(weights, norm, obs, key)
    fn = E.make_inference_fn(
        Policy(pc), chain=chain, saliency_config=sal, image_size=64, augment=AugmentConfig(kind="none")
    )
    ref = jax.jit(fn)(E.flatten_variables(variables), norm, obs, key)
    np.testing.assert_allclose(np.asarray(out["action"]), np.asarray(ref["action"]), atol=1e-5)
    with pytest.raises(ValueError, match="diffusion head only"):
        E.export_policy(
            tiny_config("bc_mlp", "rgbs"),
            None,
            _normalizer(),
            task="cube_push",
            saliency_config=sal,
            image_size=64,
            camera_names=("front", "side"),
            kinematic_chain=chain,
            out_path=tmp_path / "x.rgbs",
            platforms=("cpu",),
            hoist_conditioning=True,
        )
