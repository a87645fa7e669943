"""The scripted experts against MuJoCo C physics: a fast, independent check on a CPU.

The MJX env runs the same MJCF model with MuJoCo Warp; stepping it on a CPU is slow (every Warp
kernel launch is a serial loop), so measuring an expert over hundreds of episodes there takes
hours. MuJoCo C steps the identical model at tens of thousands of steps per second. This module
drives MuJoCo C with the same jitted expert (`ScriptedExpert.init_from` / `act_from`) and the same
episode seeds as `rgbs_jax.experts.evaluate` (`episode_keys(seed)` -> initial state and expert
noise), one world at a time: `python -m rgbs_jax.experts.evaluate --physics mujoco ...`.
"""

from __future__ import annotations

import collections
import time
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.robot import constants as rc
from envs.tasks import get_task
from rgbs_jax.experts.registry import SCRIPTS
from rgbs_jax.experts.rollout import episode_keys
from rgbs_jax.experts.script import ScriptedExpert
from rgbs_jax.sim import model as model_lib
from rgbs_jax.sim.env import CONTROL_HZ


def host_env(task: str, physics_dt: float = 0.002):
    """What `ScriptedExpert` needs of an env (model, task, name), without building MJX."""
    spec = get_task(task)
    m = model_lib.load_model(spec)
    m.opt.timestep = physics_dt
    return types.SimpleNamespace(mj_model=m, task=spec, config=types.SimpleNamespace(task=task))


def start_episode(env, init) -> mujoco.MjData:
    """MjData of the robot at home with the task's object placed at `init` (2,), as `Env.reset_to`."""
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
    d.ctrl[:] = qh[:rc.NUM_JOINTS]
    mujoco.mj_forward(m, d)
    return d


def run_mujoco_episode(env, expert, init, key, num_steps: int, substeps: int = 25):
    """Runs `expert` for `num_steps` 20 Hz steps from object position `init` (2,).

    Returns (final MjData, per-step list of (phase, success, finished), final expert state)."""
    m, spec = env.mj_model, env.task
    d = start_episode(env, init)
    act = _jitted(expert, "act_from")
    es = _jitted(expert, "init_from")(key, jnp.asarray(d.qpos, jnp.float32),
                                      jnp.asarray(init, jnp.float32))
    log = []
    for _ in range(num_steps):
        es, a = act(es, jnp.asarray(d.qpos, jnp.float32))
        d.ctrl[:] = np.asarray(a)
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        log.append((int(es.phase), bool(spec.success(jnp.asarray(d.qpos), None)),
                    bool(es.finished)))
    return d, log, es


_JIT: dict = {}


def _jitted(expert, name: str):
    key = (id(expert), name)
    if key not in _JIT:
        _JIT[key] = jax.jit(getattr(expert, name))
    return _JIT[key]


def make_host_expert(task: str):
    env = host_env(task)
    return env, ScriptedExpert(env, SCRIPTS[task])


def evaluate_expert_mujoco(task: str, episodes: int, *, seed: int = 0,
                           num_steps: int | None = None, progress: bool = True) -> dict:
    """`rgbs_jax.experts.evaluate.evaluate_expert`'s result, on MuJoCo C physics (one world)."""
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    env, expert = make_host_expert(task)
    spec = env.task
    steps = num_steps or spec.episode_steps
    substeps = int(round(1.0 / (CONTROL_HZ * env.mj_model.opt.timestep)))
    names = expert.script.phase_names
    out = collections.defaultdict(list)
    t0 = time.perf_counter()
    for s in tqdm(range(seed, seed + episodes), desc=f"{task} expert (MuJoCo C)", unit="ep",
                  disable=not progress):
        k_env, k_expert = episode_keys(s)
        init = jax.random.uniform(k_env, (2,), minval=jnp.asarray(spec.demo_low),
                                  maxval=jnp.asarray(spec.demo_high))  # = Env.sample_init
        _, log, es = run_mujoco_episode(env, expert, np.asarray(init), k_expert, steps, substeps)
        phases, succ, fin = (np.array(v) for v in zip(*log))
        out["seeds"].append(s)
        out["successes"].append(bool(succ[-1]))
        out["end_phase"].append(names[int(phases[-1])])
        out["retries"].append(int(es.retries))
        out["finish_step"].append(int(np.argmax(fin)) if fin.any() else -1)
        out["first_success"].append(int(np.argmax(succ)) if succ.any() else -1)
    res = dict(out)
    res["seconds_total"] = time.perf_counter() - t0
    res["seconds_first_batch"] = None
    res["steps_per_second"] = episodes * steps / res["seconds_total"]
    res["episodes"] = episodes
    res["success_rate"] = float(np.mean(res["successes"]))
    return res
