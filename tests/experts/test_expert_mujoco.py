"""The scripted experts succeed from demo-range initial states, run against MuJoCo C physics (the
same model the MJX env steps; fast on a CPU). The batched MJX path is in test_expert_rollout.py."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from mujoco_expert_util import make_host_expert, run_mujoco_episode

from envs.tasks import TASKS

TASK_NAMES = sorted(TASKS)


def _episode(task, seed):
    env, expert = make_host_expert(task)
    rng = np.random.default_rng(seed)
    init = rng.uniform(env.task.demo_low, env.task.demo_high).astype(np.float32)
    d, log, es = run_mujoco_episode(env, expert, init, jax.random.PRNGKey(seed), env.task.episode_steps)
    return env, d, log, es


@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_succeeds_from_a_seeded_demo_state(task):
    env, d, log, es = _episode(task, seed=11)
    phases = [p for p, *_ in log]
    assert bool(es.finished), f"{task}: script did not finish, phases {sorted(set(phases))}"
    assert log[-1][1], f"{task}: not successful at the end (object qpos {d.qpos[22:25]})"
    # the phases run in order (a retry may jump back, rotate_cross only)
    if task != "rotate_cross":
        assert phases == sorted(phases)
    first = next(t for t, (_, s, *_) in enumerate(log) if s)
    assert first < env.task.episode_steps - 20, "success reached with too little margin"


@pytest.mark.slow
@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_succeeds_from_corner_and_random_demo_states(task):
    # The corners of the demo range and 4 random states. The experts are not perfect (collection
    # keeps successful episodes only): cube_push succeeds on 98 of 100 seeds, so one miss in 8 is
    # allowed; the rate itself is checked over 100 seeds below.
    env, expert = make_host_expert(task)
    lo, hi = np.asarray(env.task.demo_low), np.asarray(env.task.demo_high)
    inits = [lo, hi, np.array([lo[0], hi[1]]), np.array([hi[0], lo[1]])]
    inits += list(np.random.default_rng(3).uniform(lo, hi, size=(4, 2)))
    failed = []
    for i, init in enumerate(inits):
        d, log, _ = run_mujoco_episode(
            env, expert, np.asarray(init, np.float32), jax.random.PRNGKey(100 + i), env.task.episode_steps
        )
        if not log[-1][1]:
            failed.append((tuple(np.round(init, 3)), d.qpos[22:25].round(3).tolist()))
    assert len(failed) <= 1, f"{task}: failed from {failed}"


# Measured on seeds 0-99 (README): pick_place 100, cube_push 98, rotate_cross 100.
MIN_SUCCESSES_OF_100 = {"pick_place": 98, "cube_push": 96, "rotate_cross": 98}


@pytest.mark.slow
@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_success_rate_over_100_seeds(task):
    from rgbs_jax.experts.mujoco_check import evaluate_expert_mujoco

    res = evaluate_expert_mujoco(task, 100, progress=False)
    fails = [s for s, ok in zip(res["seeds"], res["successes"]) if not ok]
    assert sum(res["successes"]) >= MIN_SUCCESSES_OF_100[task], f"{task}: failed seeds {fails}"


@pytest.mark.slow
def test_touch_expert_success_and_blind_ceiling():
    """The touch-correcting pick_place expert (issue 33; rates measured in
    bench/raw/2026-12-18-cpu-session20/a-experts/NOTES.md): >= 95 % of 40 seeded demonstrations
    with some corrections, and, blind (aimed at the demonstration range's centre), >= 40 % of
    the 121 evaluation states."""
    from rgbs_jax.experts.mujoco_check import evaluate_expert_mujoco

    res = evaluate_expert_mujoco("pick_place", 40, expert="touch", progress=False)
    assert sum(res["successes"]) >= 38, res["successes"]
    assert 0 < sum(c > 0 for c in res["corrections"]) < 40
    blind = evaluate_expert_mujoco("pick_place", expert="touch", blind=True, states="all", progress=False)
    assert blind["episodes"] == 121 and sum(blind["successes"]) >= 49, sum(blind["successes"])
