"""The touch-correcting expert (issue 33): expert kinds in the config, the per-step `correction`
array in datasets, the collection guard, and (slow, MuJoCo C) that its actions depend on touch,
not on the hidden pose."""

import sys
from pathlib import Path

import numpy as np
import pytest

from rgbs_jax.config import TrainConfig, config_diffs, preset_dict, resolve_stored
from rgbs_jax.data.storage import DatasetReader, DatasetSchema, DatasetWriter
from rgbs_jax.experts.kinds import effective_expert, expert_suffix

# the data tests' helpers live beside them in tests/data (pytest's rootdir-less "prepend" import
# mode puts only this file's folder on sys.path, and CI runs from a non-editable install)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "data"))
from rgbs_data_testutil import make_episode, tiny_schema  # noqa: E402


def _without_expert(d):
    return {**d, "data": {k: v for k, v in d["data"].items() if k not in ("expert", "aim_noise_share")}}


def test_effective_expert_and_dataset_names():
    assert effective_expert("pick_place", "touch") == "touch"
    assert effective_expert("cube_push", "touch") == "perfect"  # no touch expert (see docs)
    assert effective_expert("rotate_cross", "touch") == "touch"
    assert effective_expert("rotate_cross", "perfect") == "perfect"
    assert effective_expert("pick_place", "perfect") == "perfect"
    with pytest.raises(ValueError, match="expert must be one of"):
        effective_expert("pick_place", "teleop")
    assert expert_suffix("perfect") == "" and expert_suffix("touch") == "_touch"
    assert expert_suffix("touch", 0.25) == "_touch25"
    cfg = TrainConfig.from_dict({**preset_dict("cpu"), "physics": "warp"})
    assert cfg.data.expert == "touch" and cfg.expert == "touch"
    assert cfg.dataset_path.endswith("pick_place_64px_touch.zarr")
    perfect = TrainConfig.from_dict(
        {**preset_dict("cpu"), "physics": "warp", "data": {**preset_dict("cpu")["data"], "expert": "perfect"}}
    )
    assert perfect.dataset_path.endswith("pick_place_64px.zarr")  # the old cached name
    mujoco = TrainConfig.from_dict({**preset_dict("cpu"), "physics": "mujoco"})
    assert mujoco.dataset_path.endswith("pick_place_64px_mujoco_touch.zarr")  # backend, then expert
    push = TrainConfig.from_dict({**preset_dict("cpu", task="cube_push"), "physics": "warp"})
    assert push.expert == "perfect" and push.dataset_path.endswith("cube_push_64px.zarr")
    for preset, eval_steps in (("cpu", 350), ("gpu", 450)):
        cross = TrainConfig.from_dict({**preset_dict(preset, task="rotate_cross"), "physics": "warp"})
        assert cross.expert == "touch"
        assert cross.dataset_path.endswith(f"rotate_cross_{cross.data.image_size}px_touch.zarr")
        assert cross.data.collect_steps == 550 and cross.eval.steps == eval_steps  # re-sweeps
    old_cross = TrainConfig.from_dict(
        {
            **preset_dict("cpu", task="rotate_cross"),
            "physics": "warp",
            "data": {**preset_dict("cpu")["data"], "expert": "perfect"},
        }
    )
    assert old_cross.dataset_path.endswith("rotate_cross_64px.zarr")  # the perfect-aim data's name
    with pytest.raises(ValueError, match="data.expert"):
        TrainConfig.from_dict({**preset_dict("cpu"), "data": {"expert": "oracle"}})
    with pytest.raises(ValueError, match="data.aim_noise_share"):
        TrainConfig.from_dict({**preset_dict("cpu"), "data": {"aim_noise_share": 1.5}})


def test_a_run_stored_before_the_expert_field_is_the_perfect_experts():
    new = TrainConfig.from_dict(preset_dict("cpu")).to_dict()
    old = resolve_stored(_without_expert(new))
    assert old["data"]["expert"] == "perfect"
    assert any(d.startswith("data.expert: 'perfect' -> 'touch'") for d in config_diffs(old, new))
    again = {**new, "data": {**new["data"], "expert": "perfect"}}
    assert config_diffs(old, again) == []  # resumed with data.expert=perfect: the same experiment
    # a task without a touch expert collects the same data under the new default: no difference
    push = TrainConfig.from_dict(preset_dict("cpu", task="cube_push")).to_dict()
    assert config_diffs(resolve_stored(_without_expert(push)), push) == []
    # rotate_cross has one now: a run stored before it is the perfect expert's
    cross = TrainConfig.from_dict(preset_dict("cpu", task="rotate_cross")).to_dict()
    assert any(
        d.startswith("data.expert: 'perfect' -> 'touch'")
        for d in config_diffs(resolve_stored(_without_expert(cross)), cross)
    )


def test_correction_is_an_optional_step_array(tmp_path):
    plain = tiny_schema()
    assert "extra_steps" not in plain.to_dict()  # an old dataset's schema (and checksum) unchanged
    assert DatasetSchema.from_dict(plain.to_dict()) == plain
    schema = DatasetSchema(**{**plain.__dict__, "extra_steps": ("correction",)})
    assert schema.step_keys[-1] == "correction"
    assert DatasetSchema.from_dict(schema.to_dict()) == schema
    with pytest.raises(ValueError, match="extra_steps"):
        DatasetSchema(**{**plain.__dict__, "extra_steps": ("nonsense",)})
    steps, meta = make_episode(0, 5, schema)
    steps["correction"] = np.array([0, 1, 1, 0, 0], np.uint8)
    with DatasetWriter(tmp_path / "touch.zarr", schema, {"expert": "touch"}) as w:
        missing = {k: v for k, v in steps.items() if k != "correction"}
        with pytest.raises(ValueError, match="missing \\['correction'\\]"):
            w.append_episode(missing, meta)
        w.append_episode(steps, meta)
    r = DatasetReader(tmp_path / "touch.zarr")
    np.testing.assert_array_equal(r.array("correction"), [0, 1, 1, 0, 0])
    np.testing.assert_array_equal(r.rows("correction", 1, 3), [1, 1])
    assert "correction" in r.load().data
    # a dataset without it stays readable, and says it has no such array
    steps, meta = make_episode(1, 4)
    with DatasetWriter(tmp_path / "old.zarr", plain, {}) as w:
        w.append_episode(steps, meta)
    old = DatasetReader(tmp_path / "old.zarr")
    assert "correction" not in old.load().data
    with pytest.raises(KeyError, match="correction"):
        old.array("correction")
    with pytest.raises(KeyError, match="correction"):
        old.rows("correction", 0, 4)


def test_collection_refuses_to_mix_experts(tmp_path):
    from rgbs_jax.collect import check_expert

    steps, meta = make_episode(0, 4)
    with DatasetWriter(tmp_path / "perfect.zarr", tiny_schema(), {"source": "x"}) as w:
        w.append_episode(steps, meta)
    check_expert(tmp_path / "perfect.zarr", "perfect", 0.5)  # no "expert" metadata: perfect-aim
    with pytest.raises(ValueError, match="collected by the 'perfect' expert"):
        check_expert(tmp_path / "perfect.zarr", "touch", 0.5)
    check_expert(tmp_path / "missing.zarr", "touch", 0.5)  # a new dataset: nothing to check


def test_blind_cli_refuses_what_it_cannot_run(capsys):
    from rgbs_jax.experts import evaluate

    for argv, msg in (
        (["--task", "pick_place", "--blind", "--expert", "perfect"], "drop --expert"),
        (["--task", "cube_push", "--blind"], "no touch-correcting expert"),
        (["--task", "pick_place", "--blind"], "add --physics mujoco"),
        (["--task", "rotate_cross", "--blind"], "add --physics mujoco"),
        (["--task", "pick_place", "--noise-share", "2"], "--noise-share"),
    ):
        with pytest.raises(SystemExit):
            evaluate.main(argv)
        assert msg in capsys.readouterr().err, argv


@pytest.mark.slow
def test_actions_depend_on_touch_not_on_the_hidden_pose():
    """Two worlds whose cubes differ by 1.5 cm in y, the touch expert with the same estimate (the
    blind one: aimed at the demonstration range's centre): identical actions on every step before
    the first contact (the first step whose readings, and joint angles, show it), different ones
    from it on (the correction reads touch)."""
    import jax

    from rgbs_jax.experts.mujoco_check import make_host_expert, run_mujoco_episode

    env, expert = make_host_expert("pick_place", "touch", blind=True)
    key = jax.random.PRNGKey(3)
    runs = []
    for init in ((0.45, -0.04), (0.45, -0.025)):
        ctrl, touched = [], []  # ctrl before each step's action: the previous step's action

        def on_step(t, d, es, readings):
            ctrl.append(np.array(d.ctrl))
            touched.append(bool(np.asarray(readings).sum() > 0))

        d, _, _ = run_mujoco_episode(env, expert, np.asarray(init, np.float32), key, 110, on_step=on_step)
        actions = np.asarray(ctrl[1:] + [np.array(d.ctrl)])  # actions[t]: step t's action
        runs.append((actions, np.asarray(touched)))
    (a0, t0), (a1, t1) = runs
    first = int(min(np.argmax(t0), np.argmax(t1)))
    assert t0.any() and t1.any() and first > 20  # the reach is long; touch starts at the cube
    np.testing.assert_array_equal(a0[:first], a1[:first])
    assert np.abs(a0[first:] - a1[first:]).max() > 1e-3


@pytest.mark.slow
def test_touch_collection_stores_correction_and_names_its_expert(env_factory, tmp_path):
    """A tiny pick_place collection by the touch expert (the default) in the MJX env: the
    dataset holds the per-step `correction` (uint8) and says which expert made it."""
    from rgbs_jax import collect as collect_lib

    env = env_factory("pick_place")
    out = tmp_path / "touch.zarr"
    res = collect_lib.collect(env, out, 1, seed=0, num_steps=12, require_success=False, progress=False)
    assert res["kept"] == 1
    r = DatasetReader(out)
    assert r.metadata["expert"] == "touch" and r.metadata["aim_noise_share"] == 0.5
    corr = r.array("correction")
    assert corr.dtype == np.uint8 and corr.shape == (12,) and not corr.any()  # still reaching
    with pytest.raises(ValueError, match="collected by the 'touch' expert"):
        collect_lib.collect(env, out, 2, seed=0, num_steps=12, require_success=False, progress=False, expert="perfect")


def test_rotate_cross_retry_is_decided_from_the_touched_yaw():
    """rotate_cross's touch expert: after a sweep, the bar's angle is read from the palm's yaw at
    the last finger contact (the expert's memory, less CONTACT_LAG), never from the hinge; that
    angle decides a re-sweep and its yaw offset; a sweep that touched nothing searches nearer the
    bar."""
    import math
    import types

    import jax
    import jax.numpy as jnp

    from rgbs_jax.experts import rotate_cross as rcx

    plan = rcx.build_touch_plan(jax.random.PRNGKey(0), None, jnp.asarray([0.45, 0.0]), noise_share=0.0)
    assert float(plan.arc[0]) == 0.0 and plan.rel.shape == (len(rcx.TOUCH_PHASE_NAMES), 3)

    def test(yaw_deg, seen):
        es = types.SimpleNamespace(
            plan=plan, offset=jnp.zeros(()), memory=jnp.asarray([math.radians(yaw_deg), float(seen)])
        )
        retry, offset, pivot = rcx.retry_test(None, es, None, None)
        return bool(retry), math.degrees(float(offset)), np.asarray(pivot)

    lag = math.degrees(rcx.CONTACT_LAG)
    threshold = 60.0 + math.degrees(rcx.SUCCESS_MARGIN) + lag  # yaw above which it stops
    retry, offset, pivot = test(threshold - 5.0, True)
    assert retry and offset == pytest.approx(threshold - 5.0 - lag, abs=1e-3)
    np.testing.assert_allclose(pivot, np.asarray(plan.pivot))
    assert not test(threshold + 5.0, True)[0]
    retry, offset, pivot = test(80.0, False)  # nothing touched: search, same yaw
    assert retry and offset == 0.0
    np.testing.assert_allclose(pivot - np.asarray(plan.pivot), [-rcx.SEARCH_SHIFT, 0.0, 0.0], atol=1e-6)
    with pytest.raises(ValueError, match="noise_share"):
        rcx.make_touch_script(noise_share=-0.1)


@pytest.mark.slow
def test_rotate_cross_remembers_the_yaw_of_touching_sweep_steps():
    """`remember` keeps the palm's yaw (FK of the joint angles) of sweep steps whose fingers touch
    and forgets it on the next approach; zero readings leave it unchanged."""
    import jax
    import jax.numpy as jnp

    from envs.robot import constants as rc
    from rgbs_jax.experts import rotate_cross as rcx
    from rgbs_jax.experts.mujoco_check import host_env
    from rgbs_jax.experts.script import ScriptedExpert

    expert = ScriptedExpert(host_env("rotate_cross"), rcx.make_touch_script())
    q = expert.q_home
    es = expert.init_from(jax.random.PRNGKey(0), jnp.zeros(rc.NUM_JOINTS + 1).at[:22].set(q), jnp.asarray([0.45, 0.0]))
    assert es.memory.shape == (2,)
    remember = jax.jit(lambda e, r: rcx.remember(expert, e, q, r))
    sweeping = es.replace(phase=jnp.asarray(rcx._SWEEP), memory=jnp.asarray([1.0, 1.0]))
    zeros = jnp.zeros(rc.NUM_TACTILE_NODES)
    np.testing.assert_allclose(remember(sweeping, zeros), [1.0, 1.0])
    np.testing.assert_allclose(remember(sweeping.replace(phase=jnp.asarray(0)), zeros), [0.0, 0.0])
    touching = zeros.at[rc.TACTILE_NODE_NAMES.index("middle_tip_7")].set(1.0)
    yaw = float(rcx.palm_yaw(expert, q))
    assert abs(yaw) < 1e-3  # home: the palm's yaw is 0
    np.testing.assert_allclose(remember(sweeping, touching), [yaw, 1.0], atol=1e-6)


@pytest.mark.slow
def test_rotate_cross_actions_depend_on_touch_not_on_the_hidden_pose():
    """rotate_cross: two worlds whose crosses' hubs differ by 1.5 cm in x, the blind touch expert
    (aimed at the demonstration range's centre): identical actions on every step before the first
    finger contact, different ones after it (the landing check, the re-sweep test and its angle
    read touch and the joint angles, never the hinge)."""
    import jax

    from rgbs_jax.experts.mujoco_check import make_host_expert, run_mujoco_episode

    env, expert = make_host_expert("rotate_cross", "touch", blind=True)
    key = jax.random.PRNGKey(5)
    runs = []
    for init in ((0.45, 0.0), (0.465, 0.0)):
        ctrl, touched = [], []

        def on_step(t, d, es, readings):
            ctrl.append(np.array(d.ctrl))
            touched.append(bool(np.asarray(readings).sum() > 0))

        d, _, _ = run_mujoco_episode(env, expert, np.asarray(init, np.float32), key, 260, on_step=on_step)
        actions = np.asarray(ctrl[1:] + [np.array(d.ctrl)])
        runs.append((actions, np.asarray(touched), float(d.qpos[22])))
    (a0, t0, h0), (a1, t1, h1) = runs
    first = int(min(np.argmax(t0), np.argmax(t1)))
    assert t0.any() and t1.any() and first > 20
    np.testing.assert_array_equal(a0[:first], a1[:first])
    assert np.abs(a0[first:] - a1[first:]).max() > 1e-3
    assert h0 != h1  # and the crosses end differently
