"""MuJoCo C physics under the env (`EnvConfig.physics="mujoco"`, rgbs_jax.sim.cphysics): the same
trajectories as MuJoCo Warp while the robot touches nothing, the error bits per world, the
backend's name in the env and the run config."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.robot import constants as rc
from rgbs_jax import config as config_lib
from rgbs_jax.sim import cphysics, make_env
from rgbs_jax.sim import env as env_lib

# Contact-free agreement with MuJoCo Warp: joint positions (rad / m) after each control step. Both
# step the same model; Warp in float32, MuJoCo C in float64 with the state rounded to float32
# between control steps. Measured: 3.6e-7 over 10 steps (session 20's NOTES).
CONTACT_FREE_QPOS_TOL = 1e-5


def _wiggle(env, worlds):
    home = env.qpos_home[: rc.NUM_JOINTS]

    def policy(s, t):
        t = t.astype(jnp.float32)
        a = home.at[0].add(0.15 * jnp.sin(0.2 * t)).at[1].add(0.1 * jnp.sin(0.3 * t))
        return jnp.broadcast_to(a, (worlds, rc.NUM_JOINTS))

    return policy


def test_backend_names_default_and_refusal():
    assert config_lib.PHYSICS_BACKENDS == cphysics.PHYSICS_BACKENDS
    assert env_lib.EnvConfig().physics == cphysics.default_physics() == config_lib.default_physics()
    assert cphysics.default_physics() == ("mujoco" if jax.default_backend() == "cpu" else "warp")
    with pytest.raises(ValueError, match=r"physics must be one of \['warp', 'mujoco'\], got 'bullet'"):
        make_env("pick_place", num_worlds=1, physics="bullet")


def test_run_config_records_the_backend_and_keeps_its_data_apart():
    cfg = config_lib.load_config("cpu")
    assert cfg.physics == config_lib.default_physics() and cfg.to_dict()["physics"] == cfg.physics
    warp = config_lib.load_config("cpu", sets=["physics=warp", "data.expert=perfect"])
    mj = config_lib.load_config("cpu", sets=["physics=mujoco", "data.expert=perfect"])
    assert warp.dataset_path.endswith("pick_place_64px.zarr")  # the name older runs collected to
    assert mj.dataset_path.endswith("pick_place_64px_mujoco.zarr")
    with pytest.raises(ValueError, match="physics"):
        config_lib.load_config("cpu", sets=["physics=bullet"])
    # a run stored before the field simulated with Warp: resuming it with MuJoCo C is another experiment
    old = warp.to_dict()
    del old["physics"]
    assert config_lib.resolve_stored(old)["physics"] == "warp"
    assert config_lib.config_diffs(config_lib.resolve_stored(old), mj.to_dict()) == ["physics: 'warp' -> 'mujoco'"]
    assert config_lib.config_diffs(config_lib.resolve_stored(old), warp.to_dict()) == []


@pytest.mark.slow  # ~80 s on the 2-core CPU: MuJoCo Warp's side (touch compiled, each kernel a serial loop)
def test_contact_free_trajectory_matches_warp():
    worlds, steps = 1, 4
    qpos, obs0 = {}, {}
    for physics in ("mujoco", "warp"):
        env = make_env("pick_place", num_worlds=worlds, image_size=16, render=False, tactile=True, physics=physics)
        s0 = env.batch_reset_to(jnp.asarray(env.task.eval_states[:worlds]))
        out, rec = jax.jit(
            lambda s: env_lib.rollout(env, s, _wiggle(env, worlds), steps, record=lambda x: x.data.qpos)
        )(s0)
        env.check_errors(out)
        assert not np.asarray(out.solver_limited).any()
        qpos[physics], obs0[physics] = np.asarray(rec), jax.device_get(s0)
    moved = np.abs(qpos["mujoco"][-1, :, 0] - qpos["mujoco"][0, :, 0]).max()
    assert moved > 1e-3, "the arm should move"
    np.testing.assert_allclose(qpos["mujoco"], qpos["warp"], atol=CONTACT_FREE_QPOS_TOL, rtol=0)
    # the reset's kinematics (render and touch read them) agree to float32 rounding, except bodies
    # welded to the world (the "target" marker), whose xpos Warp's forward leaves at 0
    moving = np.flatnonzero(env.mj_model.body_weldid != 0)
    for k in ("xpos", "cvel", "subtree_com"):
        np.testing.assert_allclose(
            getattr(obs0["mujoco"].data, k)[:, moving], getattr(obs0["warp"].data, k)[:, moving], atol=1e-6
        )
    np.testing.assert_allclose(obs0["mujoco"].data.geom_xpos, obs0["warp"].data.geom_xpos, atol=1e-6)
    np.testing.assert_array_equal(obs0["mujoco"].obs["tactile"], obs0["warp"].obs["tactile"])


def test_faulty_world_is_flagged_and_the_others_unchanged():
    env = make_env("pick_place", num_worlds=2, image_size=16, render=False, tactile=False, physics="mujoco")
    s0 = env.batch_reset_to(jnp.asarray(env.task.eval_states[:2]))
    home = jnp.broadcast_to(env.qpos_home[: rc.NUM_JOINTS], (2, rc.NUM_JOINTS))
    clean = env.batch_step(s0, home)
    bad_action = env.batch_step(s0, home.at[0, 3].set(jnp.nan))
    bad_state = env.batch_step(s0.replace(data=s0.data.replace(qvel=s0.data.qvel.at[1, 0].set(jnp.nan))), home)
    assert np.asarray(clean.error).tolist() == [0, 0]
    assert np.asarray(bad_action.error).tolist() == [env_lib.ERROR_NONFINITE_ACTION, 0]
    assert np.asarray(bad_state.error).tolist() == [0, env_lib.ERROR_NONFINITE_STATE]
    assert not np.isfinite(np.asarray(bad_state.data.qpos[1])).all()  # no silent reset to qpos0
    for s, other in ((bad_action, 1), (bad_state, 0)):
        assert np.asarray(s.data.qpos[other]).tobytes() == np.asarray(clean.data.qpos[other]).tobytes()
    with pytest.raises(RuntimeError, match=r"worlds \[1\] reached a non-finite physics state"):
        env.check_errors(bad_state)
    # the callback is a pure function of its input state: the same step twice gives the same bits
    again = env.batch_step(s0, home)
    assert np.asarray(again.data.qpos).tobytes() == np.asarray(clean.data.qpos).tobytes()


def _host_args(cp, mj_data):
    """The callback's (in_names, out_names, out_shapes) for one world's MjData, as `CPhysics.step` makes them."""

    def present(k):
        return k == "time" or np.size(getattr(mj_data, k))

    outs = tuple(k for k in cp._out_names if present(k))
    return (
        tuple(k for k in cphysics.STATE_FIELDS if present(k)),
        outs,
        {k: np.shape(getattr(mj_data, k)) if k != "time" else () for k in outs},
    )


def test_world_step_does_not_depend_on_its_scratch_mjdata():
    # A sharded env steps each shard's worlds in its own callback: a world's MuJoCo C step must be a
    # function of its state fields only, not of what the scratch MjData it lands in stepped before.
    # 4 worlds under random actions (contacts with the table and the object) stepped as one batch
    # (world w always in scratch slot w) and as 4 batches of 1 in a shuffled order (one MjData
    # reused by all): bit for bit. A state field missing from STATE_FIELDS (qacc_warmstart, say)
    # fails this at the first contact-free step already.
    import mujoco

    from envs.tasks import get_task
    from rgbs_jax.sim import model as model_lib

    cfg = env_lib.EnvConfig(task="pick_place", num_worlds=4, render=False)
    m = model_lib.load_model(get_task("pick_place"))
    m.opt.timestep = cfg.physics_dt
    batched, single = cphysics.CPhysics(m), cphysics.CPhysics(m)
    d0 = mujoco.MjData(m)  # the model's defaults (mocap poses), the arm at home
    ins, outs, shapes = _host_args(batched, d0)
    home = model_lib.home_qpos(m)
    state = {k: np.stack([np.asarray(d0.time if k == "time" else getattr(d0, k), np.float32)] * 4) for k in ins}
    state["qpos"][:] = home
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    order, contacts = (3, 1, 0, 2), 0
    for _ in range(30):
        state["ctrl"] = np.clip(home[: m.nu] + rng.normal(0, 0.6, (4, m.nu)), lo, hi).astype(np.float32)
        args = [state[k] for k in ins]
        a = batched.host_step(cfg.substeps, ins, outs, shapes, *args)
        b = {w: single.host_step(cfg.substeps, ins, outs, shapes, *[x[w : w + 1] for x in args]) for w in order}
        for i, k in enumerate(outs + ("status",)):
            np.testing.assert_array_equal(a[i], np.concatenate([b[w][i] for w in range(4)]), err_msg=k)
        state.update({k: v for k, v in zip(outs, a) if k in ins})
        contacts += sum(int(d.ncon) for d in batched._free[0])
    assert contacts > 0, "the worlds should touch something"
