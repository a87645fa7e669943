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
from rgbs_jax.experts.registry import get_script
from rgbs_jax.experts.rollout import episode_keys
from rgbs_jax.experts.script import ScriptedExpert
from rgbs_jax.sim import model as model_lib
from rgbs_jax.sim.env import CONTROL_HZ


def host_env(task: str, physics_dt: float = 0.002):
    """What `ScriptedExpert` and `TouchModel` need of an env (model, task, name, image size),
    without building MJX."""
    spec = get_task(task)
    m = model_lib.load_model(spec)
    m.opt.timestep = physics_dt
    return types.SimpleNamespace(
        mj_model=m, task=spec, config=types.SimpleNamespace(task=task), image_size=rc.IMAGE_SIZE
    )


class HostTouch:
    """The env's 44 tactile node readings on MuJoCo C data (`TouchModel`'s pipeline, jitted once):
    `readings(d)` after `mj_forward`, for experts that correct from touch."""

    def __init__(self, env):
        from rgbs_jax.sim.touch import TouchModel  # pylint: disable=import-outside-toplevel
        from rgbs_jax.tactile import contact  # pylint: disable=import-outside-toplevel

        tm = TouchModel(env)
        self._fn = jax.jit(
            lambda xpos, xmat, cvel, com: contact.simulate_tactile(
                tm.samples, tm.shape, xpos, xmat, cvel, com, tm.tactile_config
            )[1]
        )

    def readings(self, d: mujoco.MjData) -> jax.Array:
        """(44,) readings [N] of the current MjData (its kinematics and velocities computed)."""
        return self._fn(d.xpos, d.xmat, d.cvel, d.subtree_com)


def start_episode(env, init) -> mujoco.MjData:
    """MjData of the robot at home with the task's object placed at `init` (2,), as `Env.reset_to`."""
    m, spec = env.mj_model, env.task
    qh = model_lib.home_qpos(m)
    mocap = np.array([m.body_pos[b] for b in np.flatnonzero(m.body_mocapid >= 0)], np.float32).reshape(-1, 3)
    qpos, mp = spec.place(jnp.asarray(qh, jnp.float32), jnp.asarray(mocap), jnp.asarray(init, jnp.float32))
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos)
    if mocap.shape[0]:
        d.mocap_pos[:] = np.asarray(mp)
    d.ctrl[:] = qh[: rc.NUM_JOINTS]
    mujoco.mj_forward(m, d)
    return d


def run_mujoco_episode(env, expert, init, key, num_steps: int, substeps: int = 25, touch=None, on_step=None):
    """Runs `expert` for `num_steps` 20 Hz steps from object position `init` (2,).

    A touch-correcting expert (`expert.reads_touch`) gets the tactile readings of each step's
    state, computed by `touch` (a `HostTouch`; built from `env` when None), as in the MJX env.
    `on_step(t, d, es, readings)`, if given, is called before each step's action.

    Returns (final MjData, per-step list of (phase, success, finished, correcting), final expert
    state)."""
    m, spec = env.mj_model, env.task
    d = start_episode(env, init)
    act = _jitted(expert, "act_from")
    es = _jitted(expert, "init_from")(key, jnp.asarray(d.qpos, jnp.float32), jnp.asarray(init, jnp.float32))
    reads = getattr(expert, "reads_touch", False)
    if reads and touch is None:
        touch = _host_touch(env)
    success = _jitted_success(spec)
    log = []
    for t in range(num_steps):
        readings = touch.readings(d) if reads else None
        if on_step is not None:
            on_step(t, d, es, readings)
        es, a = act(es, jnp.asarray(d.qpos, jnp.float32), readings)
        d.ctrl[:] = np.asarray(a)
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        if reads:
            mujoco.mj_forward(m, d)  # this state's kinematics and velocities, for its readings
        flags = jax.device_get((es.phase, success(d.qpos), es.finished, es.correcting))
        log.append((int(flags[0]), bool(flags[1]), bool(flags[2]), bool(flags[3])))
    return d, log, es


_TOUCH: dict = {}
_SUCCESS: dict = {}


def _jitted_success(spec):
    if spec.name not in _SUCCESS:
        _SUCCESS[spec.name] = jax.jit(lambda qpos: spec.success(qpos, None))
    return _SUCCESS[spec.name]


def _host_touch(env) -> HostTouch:
    key = id(env.mj_model)
    if key not in _TOUCH:
        _TOUCH[key] = HostTouch(env)
    return _TOUCH[key]


_JIT: dict = {}


def _jitted(expert, name: str):
    key = (id(expert), name)
    if key not in _JIT:
        _JIT[key] = jax.jit(getattr(expert, name))
    return _JIT[key]


def make_host_expert(task: str, expert: str = "perfect", **options):
    """(host env, `ScriptedExpert` of the `expert` kind; options: `get_script`'s)."""
    env = host_env(task)
    return env, ScriptedExpert(env, get_script(task, expert, **options))


def evaluate_expert_mujoco(
    task: str,
    episodes: int | None = None,
    *,
    seed: int = 0,
    num_steps: int | None = None,
    progress: bool = True,
    expert: str = "perfect",
    states: str | None = None,
    **options,
) -> dict:
    """`rgbs_jax.experts.evaluate.evaluate_expert`'s result, on MuJoCo C physics (one world).

    Args:
      episodes: episodes from seeds seed .. seed + episodes - 1, the object drawn in the
        demonstration range as `Env.sample_init` does (None with `states`: every selected state).
      expert, options: the expert kind and `get_script` options (noise_share, blind).
      states: None, or one of `envs.tasks.base.EVAL_STATE_SETS`: run the task's fixed evaluation
        states of that set instead (episode i gets the expert key of seed + i); the result then
        also holds "state_index" and "in_demo_range" per episode.

    The result also holds, per episode, "corrections" (touch corrections taken) and
    "correction_frames" (steps spent in a correction, `ExpertState.correcting`), and "steps".
    """
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    from envs.tasks.base import in_demo_range, select_eval_states  # pylint: disable=import-outside-toplevel

    env, expert_obj = make_host_expert(task, expert, **options)
    spec = env.task
    if states is not None:
        idx = select_eval_states(spec, states)
        if episodes is not None:
            idx = idx[:episodes]
        inits = [np.asarray(spec.eval_states[i], np.float32) for i in idx]
    else:
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be a positive int, got {episodes!r}")
        idx, inits = None, None
    n = len(inits) if inits is not None else episodes
    steps = num_steps or spec.episode_steps
    substeps = int(round(1.0 / (CONTROL_HZ * env.mj_model.opt.timestep)))
    names = expert_obj.script.phase_names
    out = collections.defaultdict(list)
    t0 = time.perf_counter()
    for i, s in enumerate(
        tqdm(range(seed, seed + n), desc=f"{task} expert (MuJoCo C)", unit="ep", disable=not progress)
    ):
        k_env, k_expert = episode_keys(s)
        if inits is None:
            init = jax.random.uniform(
                k_env, (2,), minval=jnp.asarray(spec.demo_low), maxval=jnp.asarray(spec.demo_high)
            )  # = Env.sample_init
        else:
            init = inits[i]
            out["state_index"].append(int(idx[i]))
            out["in_demo_range"].append(bool(in_demo_range(spec)[idx[i]]))
        _, log, es = run_mujoco_episode(env, expert_obj, np.asarray(init), k_expert, steps, substeps)
        phases, succ, fin, corr = (np.array(v) for v in zip(*log))
        out["corrections"].append(int(es.corrections))
        out["correction_frames"].append(int(corr.sum()))
        end = int(np.argmax(fin)) + 1 if fin.any() else steps
        out["steps"].append(end)
        out["seeds"].append(s)
        out["successes"].append(bool(succ[-1]))
        out["end_phase"].append(names[int(phases[-1])])
        out["retries"].append(int(es.retries))
        out["finish_step"].append(int(np.argmax(fin)) if fin.any() else -1)
        out["first_success"].append(int(np.argmax(succ)) if succ.any() else -1)
    res = dict(out)
    res["seconds_total"] = time.perf_counter() - t0
    res["seconds_first_batch"] = None
    res["steps_per_second"] = n * steps / res["seconds_total"]
    res["episodes"] = n
    res["success_rate"] = float(np.mean(res["successes"]))
    return res
