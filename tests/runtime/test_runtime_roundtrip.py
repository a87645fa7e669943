"""Round trip: an exported policy driven through the runtime on simulated observations converted to
the real robot's formats (xArm degrees, LEAP motor order and zero at pi, native-resolution images,
RealSense intrinsics, EasyHeC camera-from-base) gives the in-process policy's actions."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import jax
import mujoco
import numpy as np
import pytest
from conftest import CROP, RENDER_SIZE

NATIVE_W, NATIVE_H = 268, 201  # 4:3-ish stream; centre square 201 = 3 x RENDER_SIZE
X0 = (NATIVE_W - NATIVE_H) // 2


def _leap_by_name(q_hand):
    """Test-side LEAP conversion by joint names (independent of the runtime's permutation)."""
    sim_names = [f"{f}_{j}" for f in ("index", "middle", "ring") for j in ("mcp", "rot", "pip", "dip")]
    sim_names += [f"thumb_{j}" for j in ("cmc", "axl", "mcp", "ipl")]
    motor_names = [f"{f}_{j}" for f in ("index", "middle", "ring") for j in ("rot", "mcp", "pip", "dip")]
    motor_names += [f"thumb_{j}" for j in ("cmc", "axl", "mcp", "ipl")]
    q_hand = np.asarray(q_hand, np.float64)
    return np.stack([q_hand[..., sim_names.index(n)] for n in motor_names], -1) + math.pi


def _sim_scene(exported, qs):
    """MuJoCo cameras (at RENDER_SIZE) and tactile site positions for each joint vector in qs."""
    from rgbs_jax.saliency.camera import mujoco_camera_params
    from rgbs_jax.sim.model import home_qpos, tactile_site_ids

    m = exported.mj_model
    d = mujoco.MjData(m)
    sites = tactile_site_ids(m)
    positions = []
    for q in qs:
        d.qpos[:] = home_qpos(m)
        d.qpos[:22] = q
        mujoco.mj_forward(m, d)
        positions.append(d.site_xpos[sites].copy())
    cams = mujoco_camera_params(
        d.cam_xpos.copy(), d.cam_xmat.copy(), m.cam_fovy.copy(), width=RENDER_SIZE, height=RENDER_SIZE
    )
    return cams, np.stack(positions)


def _calibration_from_sim(cams):
    """Real-format calibration whose crop+resize to RENDER_SIZE is exactly the sim camera."""
    out = {}
    s = NATIVE_H / RENDER_SIZE
    for i, name in enumerate(("front", "side")):
        K = np.asarray(cams.K[i], np.float64)
        T = np.eye(4)
        T[:3, :3] = np.asarray(cams.R[i], np.float64)
        T[:3, 3] = np.asarray(cams.t[i], np.float64)
        out[name] = {
            "intrinsics": {
                "width": NATIVE_W,
                "height": NATIVE_H,
                "fx": K[0, 0] * s,
                "fy": K[1, 1] * s,
                "ppx": (K[0, 2] + 0.5) * s - 0.5 + X0,
                "ppy": (K[1, 2] + 0.5) * s - 0.5,
                "model": "inverse_brown_conrady",
                "coeffs": [0.0] * 5,
            },
            "Tc_c2b": T.tolist(),
        }  # base = world in the sim model
    return {"cameras": out}


def _native(img, rs):
    """(S, S, 3) uint8 -> (NATIVE_H, NATIVE_W, 3): 3x nearest upsampling inside random borders."""
    big = np.repeat(np.repeat(img, 3, axis=0), 3, axis=1)
    out = rs.integers(0, 256, (NATIVE_H, NATIVE_W, 3), dtype=np.uint8)
    out[:, X0 : X0 + NATIVE_H] = big
    return out


def _in_process(exported, rgb, qs, tactile, positions, cams, saliency_cfg, key):
    """The reference: sim-convention inputs through the training code path (no export)."""
    import jax.numpy as jnp

    from rgbs_jax.data.augment import AugmentConfig, augment_images
    from rgbs_jax.saliency.contacts import saliency_from_contacts

    sal = jnp.stack(
        [saliency_from_contacts(p, f, cams, saliency_cfg, image_size=RENDER_SIZE) for p, f in zip(positions, tactile)]
    )  # (T, C, S, S)
    rgb_f, sal = augment_images(key, jnp.asarray(rgb, jnp.float32) / 255.0, sal, AugmentConfig(**CROP), train=False)
    nz = exported.normalizer
    obs = {
        "rgb": rgb_f[None],
        "saliency": sal[None],
        "proprio": nz.normalize("proprio", jnp.asarray(qs, jnp.float32))[None],
        "tactile": nz.normalize("tactile", jnp.asarray(tactile, jnp.float32))[None],
    }
    act = jax.jit(exported.policy.predict_action_chunk)(exported.variables, obs, key)[0]
    return np.asarray(nz.unnormalize("action", act)), np.asarray(sal)


@pytest.mark.parametrize("variant", ["constant"])
def test_runtime_matches_in_process_policy(exported, variant):
    from rgbs_jax.runtime import RuntimePolicy

    rs = np.random.default_rng(3)
    T = exported.config.obs_horizon
    qs = exported.home + rs.normal(0.0, 0.05, (T, 22))
    qs[:, 6:] = np.abs(qs[:, 6:]) + 0.1  # a slightly curled hand
    tactile = np.zeros((T, 44))
    tactile[:, :32] = rs.uniform(0.2, 3.0, (T, 32))  # fingertips pressing
    tactile[:, 40:] = rs.uniform(0.0, 2.0, (T, 4))  # palm FSRs
    rgb = rs.integers(0, 256, (T, 2, RENDER_SIZE, RENDER_SIZE, 3), dtype=np.uint8)
    cams, positions = _sim_scene(exported, qs)
    calibration = _calibration_from_sim(cams)
    key = jax.random.PRNGKey(7)

    sal_cfg = exported.saliency
    if variant == "constant":
        sal_cfg = dataclasses.replace(sal_cfg, sigma_min=6.0, sigma_max=6.0)
    want_q, want_sal = _in_process(exported, rgb, qs, tactile, positions, cams, sal_cfg, key)
    assert want_sal.max() > 0.1, "tactile nodes should be visible in the test cameras"

    rt = RuntimePolicy(exported.path, calibration, arm_unit="deg", saliency_width=variant)
    rt.reset()
    for t in range(T):
        obs = {
            "images": {"front": _native(rgb[t, 0], rs), "side": _native(rgb[t, 1], rs)},
            "arm": np.rad2deg(qs[t, :6]),
            "hand": _leap_by_name(qs[t, 6:]),
            "tactile": tactile[t],
            "timestamp": 10.0 + t / 20,
        }
        chunk = rt.act(obs, key=np.asarray(key) if t == T - 1 else None)
    # after T pushes the history is exactly steps 0..T-1
    np.testing.assert_allclose(rt.last_saliency, want_sal, atol=2e-4)
    np.testing.assert_allclose(chunk.q, want_q, atol=2e-4, rtol=1e-4)
    np.testing.assert_allclose(chunk.arm, np.rad2deg(want_q[:, :6]), atol=2e-2)
    np.testing.assert_allclose(chunk.hand, _leap_by_name(want_q[:, 6:]), atol=2e-4)
    n = exported.config.n_action_steps
    assert chunk.q.shape == (n, 22) and len(chunk) == n
    np.testing.assert_allclose(chunk.timestamps, 10.0 + (T - 1) / 20 + np.arange(n) / 20.0)
    # the tactile channel matters: other readings give other actions
    obs["tactile"] = np.zeros(44)
    rt.history.reset()
    for _ in range(T):
        rt.history.push(rt.preprocess(dict(obs, tactile=np.zeros(44))))
    other = rt.infer(*(rt.history.stacked()[k] for k in ("rgb", "joints", "tactile")), np.asarray(key))
    assert np.abs(other["saliency"]).max() == 0.0
    assert np.abs(other["action"] - chunk.q).max() > 1e-3


def test_step_executes_queue_then_replans(exported):
    from rgbs_jax.runtime import RuntimePolicy

    rs = np.random.default_rng(4)
    cams, _ = _sim_scene(exported, [exported.home])
    rt = RuntimePolicy(exported.path, _calibration_from_sim(cams), arm_unit="rad", n_execute=2)
    obs = {
        "images": {n: rs.integers(0, 256, (NATIVE_H, NATIVE_W, 3), dtype=np.uint8) for n in ("front", "side")},
        "arm": exported.home[:6],
        "hand": _leap_by_name(exported.home[6:]),
        "tactile": np.zeros(44),
        "timestamp": 0.0,
    }
    a0 = rt.step(obs)
    assert len(rt.queue) == 1
    a1 = rt.step(dict(obs, timestamp=0.05))
    assert len(rt.queue) == 0 and len(rt.history) == exported.config.obs_horizon
    assert a1.timestamp - a0.timestamp == pytest.approx(0.05)
    rt.step(dict(obs, timestamp=0.1))  # replans
    assert len(rt.queue) == 1
    np.testing.assert_allclose(a0.arm, a0.q[:6])  # rad: no unit change on the arm


def test_runtime_imports_no_training_stack():
    code = (
        "import sys, rgbs_jax.runtime as r; bad = [m for m in ('flax', 'optax', 'orbax', "
        "'mujoco', 'rgbs_jax.policy', 'rgbs_jax.models', 'rgbs_jax.sim', 'rgbs_jax.kinematics',"
        " 'envs') if m in sys.modules]; print(bad); assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _robot_obs(exported, rs, t):
    q = exported.home + rs.normal(0.0, 0.05, 22)
    q[6:] = np.abs(q[6:]) + 0.1
    tactile = np.zeros(44)
    tactile[:32] = rs.uniform(0.0, 3.0, 32) * (rs.uniform(size=32) < 0.5)
    return {
        "images": {n: rs.integers(0, 256, (NATIVE_H, NATIVE_W, 3), dtype=np.uint8) for n in ("front", "side")},
        "arm": np.rad2deg(q[:6]),
        "hand": _leap_by_name(q[6:]),
        "tactile": tactile,
        "timestamp": t / 20,
    }


def test_streaming_step_gives_the_whole_functions_actions(exported):
    """`step` in streaming mode (each observation encoded once, when it arrives) returns the
    actions of the whole exported function on the same T_o observations and keys, and each
    prediction encodes only its own observation."""
    from rgbs_jax.runtime import RuntimePolicy

    cams, _ = _sim_scene(exported, [exported.home])
    calib = _calibration_from_sim(cams)
    whole = RuntimePolicy(exported.path, calib, n_execute=3, seed=5, streaming=False)
    stream = RuntimePolicy(exported.path, calib, n_execute=3, seed=5)
    assert stream.streaming and not whole.streaming  # the default: streaming when exported
    T = exported.config.obs_horizon
    encoded = []
    real_encode = stream.encode_step
    stream.encode_step = lambda *a: encoded.append(1) or real_encode(*a)
    rs = np.random.default_rng(11)
    per_prediction = []
    for t in range(8):  # predictions at steps 0, 3, 6
        obs = _robot_obs(exported, rs, t)
        planning = len(stream.queue) == 0
        n0 = len(encoded)
        a_s, a_w = stream.step(obs), whole.step(obs)
        np.testing.assert_allclose(a_s.q, a_w.q, atol=2e-4, rtol=1e-4)
        assert a_s.timestamp == a_w.timestamp
        if planning:
            per_prediction.append(len(encoded) - n0)
            np.testing.assert_allclose(stream.last_saliency, whole.last_saliency, atol=2e-5)
    # the first prediction encodes the one observation it repeats; later ones only the newest
    # (the T_o - 1 before it were encoded by the steps that received them)
    assert per_prediction == [1, 1, 1]
    # observations no prediction sees (outside every T_o window) are never encoded
    windows = set().union(*(range(max(0, p - T + 1), p + 1) for p in (0, 3, 6)))
    assert len(encoded) == len(windows) < 8
    assert stream.last_saliency.shape == whole.last_saliency.shape == tuple(exported.manifest["outputs"]["saliency"])


def test_artifact_without_streaming_parts(exported, tmp_path):
    """An artifact without the per-step parts (an older export, --no-streaming) runs the whole
    function by default, and streaming=True is refused with the reason."""
    from rgbs_jax.runtime import RuntimePolicy
    from rgbs_jax.runtime import artifact as art

    manifest, members = art.read_artifact(exported.path)
    assert manifest["streaming"] and art.ACT_MEMBER in members
    drop = {art.ACT_MEMBER, *(art.step_member(v) for v in manifest["variants"])}
    old = {k: v for k, v in members.items() if k not in drop}
    manifest = {k: v for k, v in manifest.items() if k not in ("checksum", "files")}
    path = tmp_path / "old.rgbs"
    art.write_artifact(path, dict(manifest, streaming=None), old)
    cams, _ = _sim_scene(exported, [exported.home])
    calib = _calibration_from_sim(cams)
    rt = RuntimePolicy(path, calib)
    assert not rt.streaming
    chunk = rt.act(_robot_obs(exported, np.random.default_rng(0), 0))
    assert np.all(np.isfinite(chunk.q))
    with pytest.raises(RuntimeError, match="streaming=True"):
        rt.encode_step(None, None, None)
    with pytest.raises(ValueError, match="holds no per-step encoder"):
        RuntimePolicy(path, calib, streaming=True)
    with pytest.raises(ValueError, match="streaming must be"):
        RuntimePolicy(exported.path, calib, streaming="yes")
