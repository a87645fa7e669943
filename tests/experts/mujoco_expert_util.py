"""Runs a scripted expert against MuJoCo C physics (one world): a fast, independent check of the
expert's strategy (the MJX env runs the same physics model; tests of the batched MJX path are in
test_expert_rollout.py)."""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.tasks import get_task
from rgbs_jax.experts.registry import SCRIPTS
from rgbs_jax.experts.script import ScriptedExpert
from rgbs_jax.sim import model as model_lib


def host_env(task: str):
    """What `ScriptedExpert` needs of an env (model, task, name), without building MJX."""
    spec = get_task(task)
    m = model_lib.load_model(spec)
    m.opt.timestep = 0.002
    return types.SimpleNamespace(mj_model=m, task=spec, config=types.SimpleNamespace(task=task))


def run_mujoco_episode(env, expert, init, key, num_steps: int, substeps: int = 25):
    """Runs `expert` for `num_steps` 20 Hz steps from object position `init` (2,).

    Returns (final MjData, list of per-step (phase, success) tuples)."""
    m, spec = env.mj_model, env.task
    qh = model_lib.home_qpos(m)
    mocap = np.array([m.body_pos[b] for b in np.flatnonzero(m.body_mocapid >= 0)],
                     np.float32).reshape(-1, 3)
    qpos, mp = spec.place(jnp.asarray(qh, jnp.float32), jnp.asarray(mocap),
                          jnp.asarray(init, jnp.float32))
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos)
    if mocap.shape[0]:
        d.mocap_pos[:] = np.asarray(mp)
    d.ctrl[:] = qh[:22]
    mujoco.mj_forward(m, d)
    act = jax.jit(expert.act_from)
    es = jax.jit(expert.init_from)(key, jnp.asarray(d.qpos, jnp.float32),
                                   jnp.asarray(init, jnp.float32))
    log = []
    for _ in range(num_steps):
        es, a = act(es, jnp.asarray(d.qpos, jnp.float32))
        d.ctrl[:] = np.asarray(a)
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        log.append((int(es.phase), bool(spec.success(jnp.asarray(d.qpos), None))))
    return d, log, es


def make_host_expert(task: str):
    env = host_env(task)
    return env, ScriptedExpert(env, SCRIPTS[task])
