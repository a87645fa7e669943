"""The experts in the batched MJX env (scan over time of vmap over worlds): the first phases of
pick_place lift the cube in every world, episodes depend only on their seed, the evaluation CLI
reports; full-episode success of every task in MJX is the slow test."""

from __future__ import annotations

import numpy as np
import pytest

from envs.tasks import TASKS
from rgbs_jax.experts import evaluate as evaluate_lib
from rgbs_jax.experts import make_expert
from rgbs_jax.experts.rollout import runner_for
from rgbs_jax.sim import make_env

_ENVS = {}


def physics_env(task):
    """2 worlds, physics only (no rendering, no touch): the fast configuration of evaluation."""
    if task not in _ENVS:
        _ENVS[task] = make_env(task, num_worlds=2, image_size=16, tactile=False, render=False)
    return _ENVS[task]


def test_make_expert_is_a_pair_of_pure_one_world_functions():
    env = physics_env("pick_place")
    init_fn, act_fn = make_expert(env)
    import jax  # noqa: PLC0415

    state = env.reset(jax.random.PRNGKey(0))
    es = init_fn(jax.random.PRNGKey(1), state)
    es2, action = act_fn(es, state)
    assert action.shape == (22,) and np.all(np.isfinite(np.asarray(action)))
    assert int(es2.timer) == 1 and int(es2.phase) == 0
    # same inputs, same outputs (pure)
    _, action_b = act_fn(es, state)
    np.testing.assert_array_equal(np.asarray(action), np.asarray(action_b))


def test_pick_place_grasp_lifts_the_cube_in_every_world():
    env = physics_env("pick_place")
    runner = runner_for(env)

    def record(state, es, action):
        return {"cube_z": state.data.qpos[:, 24], "phase": es.phase}

    lift_end = 30 + 22 + 12 + 4 + 20  # nominal pregrasp..lift durations (noise +-20 %)
    _, final, es, rec = runner.run(np.array([0, 1]), int(lift_end * 1.25), record=record)
    env.check_errors(final)
    z = np.asarray(rec["cube_z"])
    assert np.all(z[0] < 0.03)  # on the table at the start
    assert np.all(np.asarray(final.data.qpos)[:, 24] > 0.08), np.asarray(final.data.qpos)[:, 22:25]
    names = runner.expert.script.phase_names
    assert all(names[p] in ("lift", "carry") for p in np.asarray(es.phase))


def test_episode_depends_only_on_its_seed_and_evaluate_reports():
    env = physics_env("rotate_cross")
    res = evaluate_lib.evaluate_expert(env, 3, seed=4, num_steps=6, progress=False)
    assert res["seeds"] == [4, 5, 6] and len(res["successes"]) == 3  # 2 batches, last cut
    assert res["end_phase"] == ["above"] * 3 and res["success_rate"] == 0.0
    report = evaluate_lib.format_report("rotate_cross", res)
    assert "0/3 = 0.0%" in report and "seed 6: ended in phase 'above'" in report
    runner = runner_for(env)
    s_a, _, _, _ = runner.run(np.array([5, 9]), 6)
    s_b, _, _, _ = runner.run(np.array([2, 5]), 6)
    np.testing.assert_array_equal(np.asarray(s_a.init)[0], np.asarray(s_b.init)[1])
    with pytest.raises(ValueError, match="seeds must have shape"):
        runner.run(np.array([1, 2, 3]), 6)
    with pytest.raises(ValueError, match="num_steps"):
        runner.run(np.array([1, 2]), 0)


def test_evaluate_cli_refuses_bad_arguments(capsys):
    with pytest.raises(SystemExit):
        evaluate_lib.main(["--task", "juggle"])
    assert "juggle" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        evaluate_lib.main(["--task", "pick_place", "--episodes", "0"])
    assert "--episodes must be >= 1, got 0" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(TASKS))
def test_expert_succeeds_in_the_batched_mjx_env(task):
    env = physics_env(task)
    res = evaluate_lib.evaluate_expert(env, 2, seed=0, progress=False)
    assert res["success_rate"] == 1.0, evaluate_lib.format_report(task, res)
