"""The physics' overflow and solver-limit reports: with MuJoCo Warp a too-small contact buffer is an
error that names the buffer, with MuJoCo C a full arena; on either backend a solver stopped at its
iteration limit is noted in `EnvState.solver_limited`, never an error."""

from __future__ import annotations

import types

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from rgbs_jax.sim import cphysics, make_env
from rgbs_jax.sim import env as env_lib

# mujoco_warp.OverflowType, written out: the test checks the env's reading of the library's bits.
NARROWPHASE, NEFC, ITERATIONS, LS_ITERATIONS = 1 << 3, 1 << 0, 1 << 9, 1 << 10


def _fake_data(bits: int):
    return types.SimpleNamespace(_impl=types.SimpleNamespace(overflow=jnp.asarray(bits, jnp.int32)))


@pytest.mark.parametrize(
    "bits, overflowed, limited",
    [
        (0, False, False),
        (NARROWPHASE, True, False),
        (NEFC, True, False),
        (ITERATIONS, False, True),
        (LS_ITERATIONS, False, True),
        (ITERATIONS | NARROWPHASE, True, True),
    ],
)
def test_overflow_bits_are_read_as_buffers_or_solver_limits(bits, overflowed, limited):
    assert env_lib.SOLVER_LIMIT_BITS == ITERATIONS | LS_ITERATIONS
    d = _fake_data(bits)
    assert bool(env_lib._overflowed(d)) is overflowed
    assert bool(env_lib._solver_limited(d)) is limited


def _rollout(env, steps: int):
    s = env.batch_reset_to(jnp.asarray(env.task.eval_states[:2]))
    for t in range(steps):  # swing the arm down into the table and cube: many contacts
        action = s.obs["proprio"].at[:, 1].add(0.3 * (t + 1)).at[:, 2].add(0.3 * (t + 1))
        s = env.batch_step(s, action)
    return s


def test_too_small_contact_buffer_is_reported():
    # The cube resting on the table alone makes 4 contacts; 1 per world cannot hold them.
    env = make_env(
        "pick_place", num_worlds=2, image_size=16, render=False, tactile=False, contacts_per_world=1, physics="warp"
    )
    s = _rollout(env, 1)
    assert np.all(np.asarray(s.error) & env_lib.ERROR_PHYSICS_OVERFLOW)
    with pytest.raises(RuntimeError, match=r"worlds \[0, 1\] overflowed .*naconmax=1 per world"):
        env.check_errors(s)


def test_full_mujoco_arena_is_reported_as_overflow():
    # MuJoCo C has no contact buffer: it drops constraints only when the MjData arena is full. An
    # arena of 6000 bytes holds the 4 cube-table contacts but not their constraint rows.
    env = make_env("pick_place", num_worlds=2, image_size=16, render=False, tactile=False, physics="mujoco")
    spec = mujoco.MjSpec.from_file(str(env.task.xml))
    spec.memory = 6000
    small = spec.compile()
    small.opt.timestep = env.mj_model.opt.timestep
    env.cphysics = cphysics.CPhysics(small)
    s = _rollout(env, 1)
    assert np.all(np.asarray(s.error) == env_lib.ERROR_PHYSICS_OVERFLOW)
    with pytest.raises(RuntimeError, match=r"worlds \[0, 1\] filled MuJoCo C's MjData arena \(6000 bytes"):
        env.check_errors(s)


@pytest.mark.parametrize("physics", ["mujoco", "warp"])
def test_solver_iteration_limit_is_noted_not_an_error(physics):
    with pytest.raises(ValueError, match="solver_iterations must be a positive int, got 0"):
        make_env("pick_place", num_worlds=2, image_size=16, solver_iterations=0)
    env = make_env(
        "pick_place", num_worlds=2, image_size=16, render=False, tactile=False, solver_iterations=1, physics=physics
    )
    assert env.mj_model.opt.iterations == 1
    s = _rollout(env, 3)
    assert np.any(np.asarray(s.solver_limited)), "one solver iteration should not converge"
    assert np.all(np.asarray(s.error) == 0)
    env.check_errors(s)  # no error raised
    assert np.all(np.isfinite(np.asarray(s.data.qpos)))
