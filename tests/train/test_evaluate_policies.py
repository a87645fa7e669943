"""K policies in one rollout (`Evaluator`, `make_rollout(policies=K)`): each policy's worlds
move exactly as in a rollout of that policy alone, every policy gets its own results, and policies
that are not seeds of one config are refused."""

import numpy as np
import pytest
from rgbs_train_testutil import make_checkpoint, tiny_cfg, write_dataset

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import evaluate as E
from rgbs_jax.policy import Policy

STEPS = 4


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two seeds of one BC-MLP config (deterministic actions: a rollout does not depend on the
    sampling key, so the K = 2 rollout can be compared with K = 1 world by world)."""
    tmp = tmp_path_factory.mktemp("evalk")
    ds = str(write_dataset(tmp / "demos.zarr"))
    out = []
    for seed in (0, 1):
        cfg = tiny_cfg(tmp, ds, f"train.seed={seed}", head="bc_mlp", name=f"k_seed{seed}")
        out.append(make_checkpoint(cfg, ds, seed=seed))
    return tmp, ds, out


def test_world_layout():
    # 8 worlds on 2 shards of 4, 2 policies: shard 0 holds worlds 0-1 (policy 0) and 2-3 (policy 1)
    np.testing.assert_array_equal(E.world_layout(8, 4, 2), [[0, 1, 4, 5], [2, 3, 6, 7]])
    np.testing.assert_array_equal(E.world_layout(4, 4, 1), [[0, 1, 2, 3]])
    lay = E.world_layout(12, 6, 3)
    assert sorted(lay.ravel().tolist()) == list(range(12))


def test_episode_shift():
    shifts = [E.episode_shift(0, i, 25) for i in range(40)]
    assert shifts == [E.episode_shift(0, i, 25) for i in range(40)]  # reproducible
    assert all(abs(np.hypot(*d) - 25) <= 0.75 for d in shifts)  # 25 px long, whole pixels
    assert len(set(shifts)) > 30  # random directions
    assert {np.sign(d[0]) for d in shifts} >= {-1, 1} and {np.sign(d[1]) for d in shifts} >= {-1, 1}
    assert E.episode_shift(0, 5, 0) == (0, 0) and E.episode_shift(1, 5, 25) != E.episode_shift(0, 5, 25)


def test_two_policies_in_one_rollout_match_each_alone(runs, env_factory):
    _, _, (run0, run1) = runs
    lp0, lp1 = ckpt.load_policy(run0), ckpt.load_policy(run1)
    env = env_factory("pick_place")  # 2 worlds: one per policy
    evaluator = E.Evaluator.for_policies([lp0, lp1], env=env)
    request = E.EvalRequest(
        episodes=2,
        steps=STEPS,
        conditions=("normal", "occluded"),
        videos=1,
        video_every=2,
        states="all",
        random_shift=3,
    )
    res = evaluator.run([lp0, lp1], request, progress=False)
    assert len(res) == 2
    for r in res:  # 2 states x 2 conditions, one slot per policy: 4 batches
        assert [(e["condition"], e["index"]) for e in r.episodes] == [
            ("normal", 0),
            ("normal", 1),
            ("occluded", 0),
            ("occluded", 1),
        ]
        assert set(r.success) == {"normal", "occluded"} and r.num_steps == STEPS
        assert r.first_obs["occluded"].tolist() == [False]
        assert set(r.frames) == {"normal"} and r.frames["normal"][0].shape[:2] == (1, STEPS // 2)
        # Table 4's misalignment: one shift per state, the same in both conditions and for both policies
        seed = lp0.config.eval.seed
        assert [e["shift"] for e in r.episodes] == [list(E.episode_shift(seed, e["index"], 3)) for e in r.episodes]
    assert [e["shift"] for e in res[0].episodes] == [e["shift"] for e in res[1].episodes]

    # world by world against each policy alone (same init, same occlusion)
    init = np.stack([np.asarray([0.01, -0.02], np.float32)] * 2)
    occl = np.array([False, True])
    key = np.asarray([0, 7], np.uint32)
    stacked = E.jax.tree_util.tree_map(lambda a, b: np.stack([a, b]), lp0.variables, lp1.variables)
    (compiled,) = [cr.compiled for cr in evaluator.rollouts]
    both = compiled(stacked, init, occl, key)
    alone = E.make_rollout(env, Policy(lp0.policy_config), lp0.config, lp0.normalizer, STEPS, (0,), STEPS)
    q0 = np.asarray(alone(lp0.variables, init, occl, key)["final_qpos"])
    q1 = np.asarray(alone(lp1.variables, init, occl, key)["final_qpos"])
    qb = np.asarray(both["final_qpos"])
    seed_gap = min(np.abs(q0[0] - q1[0]).max(), np.abs(q0[1] - q1[1]).max())
    err = max(np.abs(qb[0] - q0[0]).max(), np.abs(qb[1] - q1[1]).max())
    print(f"seed gap {seed_gap:.4g}, K=2 vs alone {err:.4g}")
    assert seed_gap > 1e-2, "the two seeds must act differently for this test to mean anything"
    # the vmapped networks round differently (a vmapped convolution is a grouped one) and the
    # contacts amplify that over the steps: equal to well within the gap between the seeds
    assert err < 1e-3 * seed_gap


def test_policies_of_different_configs_are_refused(runs, env_factory):
    tmp, ds, (run0, _) = runs
    other = make_checkpoint(tiny_cfg(tmp, ds, head="bc_mlp", fusion="vision", name="k_vision"), ds)
    with pytest.raises(ValueError, match="must share config field 'policy'"):
        E.evaluate_policies([ckpt.load_policy(run0), ckpt.load_policy(other)], env=env_factory("pick_place"))
    with pytest.raises(ValueError, match="at least one policy"):
        E.evaluate_policies([], env=env_factory("pick_place"))
    lp0 = ckpt.load_policy(run0)
    with pytest.raises(ValueError, match="3 policies need an env"):
        E.evaluate_policies([lp0, lp0, lp0], env=env_factory("pick_place"))
    with pytest.raises(ValueError, match="runs 2 policies at once, got 1"):
        E.Evaluator.for_policies([lp0, lp0], env=env_factory("pick_place")).run([lp0])
    with pytest.raises(ValueError, match="must share config field 'policy': the evaluator"):
        E.Evaluator.for_policies([lp0], env=env_factory("pick_place")).run([ckpt.load_policy(other)])
