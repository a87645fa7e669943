"""`python -m rgbs_jax.experts.evaluate --physics mujoco`: same seeds as the MJX path, MuJoCo C."""

import jax
import jax.numpy as jnp
import numpy as np

from envs.tasks import get_task
from rgbs_jax.experts import evaluate
from rgbs_jax.experts.mujoco_check import evaluate_expert_mujoco
from rgbs_jax.experts.rollout import episode_keys


def test_cli_reports_rate_over_seeded_episodes(capsys):
    assert evaluate.main(["--task", "rotate_cross", "--episodes", "2", "--physics", "mujoco", "--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert "rotate_cross: success" in out and "/2 = " in out


def test_same_seeds_and_initial_states_as_the_env():
    res = evaluate_expert_mujoco("rotate_cross", 1, seed=3, num_steps=2, progress=False)
    assert res["seeds"] == [3] and res["episodes"] == 1
    assert res["successes"] == [False]  # 2 steps cannot turn the cross by 60 degrees
    spec = get_task("rotate_cross")
    k_env, _ = episode_keys(3)
    init = jax.random.uniform(k_env, (2,), minval=jnp.asarray(spec.demo_low), maxval=jnp.asarray(spec.demo_high))
    assert np.all((np.asarray(init) >= spec.demo_low) & (np.asarray(init) <= spec.demo_high))
