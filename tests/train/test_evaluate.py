"""Batched jitted evaluation: 2 worlds (one normal, one occluded) of the shared 48 px env for a few
steps, observations, outputs, evaluation-state sets (all / demo range / outer ring), the compiled
rollout reused through the Evaluator, the partial results file, bad input."""

import json
import os

import av
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image
from rgbs_train_testutil import make_checkpoint, tiny_cfg, write_dataset

from envs.tasks import get_task
from envs.tasks.base import EVAL_STATE_SETS, in_demo_range, select_eval_states, take_eval_states
from rgbs_jax import checkpoint as ckpt
from rgbs_jax import config as C
from rgbs_jax import evaluate as E
from rgbs_jax import video as V
from rgbs_jax.policy import Policy


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evalrun")
    ds = str(write_dataset(tmp / "demos.zarr"))
    cfg = tiny_cfg(tmp, ds, "eval.sampler=ddim", "eval.num_inference_steps=2", name="ev")
    return make_checkpoint(cfg, ds)


@pytest.fixture(scope="module")
def evaluator(run, env_factory):
    """The env and compiled rollout of `result`, reused by the later tests (same steps)."""
    return E.Evaluator.for_policies([ckpt.load_policy(run)], env=env_factory("pick_place"))


@pytest.fixture(scope="module")
def result(run, evaluator):
    lp = ckpt.load_policy(run)
    # states="all" explicitly: the preset's eval.states may differ
    (res,) = evaluator.run(
        [lp], E.EvalRequest(episodes=1, steps=5, videos=1, video_every=2, states="all"), progress=False
    )
    return lp, res


def test_eval_state_regions():
    task = get_task("pick_place")  # 12 x 12 cm demo square inside the 11 x 11 grid over 16 x 16 cm
    s = task.eval_states
    lo, hi = np.asarray(task.demo_low), np.asarray(task.demo_high)
    every, inner, outer = (select_eval_states(task, w) for w in EVAL_STATE_SETS)
    assert C.EVAL_STATES == EVAL_STATE_SETS
    np.testing.assert_array_equal(every, np.arange(121))
    assert len(inner) == 49 and len(outer) == 72  # the inner 7 x 7 and the ring around it
    assert np.all((s[inner] >= lo - 1e-6) & (s[inner] <= hi + 1e-6))
    assert np.all(np.any((s[outer] < lo - 1e-6) | (s[outer] > hi + 1e-6), axis=1))
    assert not set(inner) & set(outer) and sorted([*inner, *outer]) == list(range(121))
    assert len(np.unique(s[inner][:, 0])) == 7 and len(np.unique(s[inner][:, 1])) == 7
    np.testing.assert_array_equal(in_demo_range(task), np.isin(every, inner))
    # "all" keeps the first N; the others take N spread over the set, sorted and reproducible
    np.testing.assert_array_equal(take_eval_states(every, 5, spread=False), np.arange(5))
    eight = take_eval_states(inner, 8, spread=True)
    assert len(set(eight)) == 8 and set(eight) <= set(inner) and list(eight) == sorted(eight)
    np.testing.assert_array_equal(eight, take_eval_states(inner, 8, spread=True))
    assert len(np.unique(s[eight][:, 0])) > 1 and len(np.unique(s[eight][:, 1])) > 1
    with pytest.raises(ValueError, match="middle"):
        select_eval_states(task, "middle")


def test_both_conditions_in_one_rollout(result, env_factory):
    lp, res = result
    env = env_factory("pick_place")
    assert set(res.success) == {"normal", "occluded"}
    assert [(e["condition"], e["index"]) for e in res.episodes] == [("normal", 0), ("occluded", 0)]
    assert all(isinstance(e["success"], bool) for e in res.episodes)
    # simulator errors (failures) and solver-limit notes are kept per episode
    assert all(e["error"] == 0 and isinstance(e["solver_limited"], bool) for e in res.episodes)
    assert res.num_steps == 5 and res.env_steps_per_s > 0
    # compiled once ahead of time, then the single batch timed alone
    assert res.compile_s > 0 and res.run_s > 0 and res.states == "all"
    assert res.env_steps_per_s == pytest.approx(2 * 5 / res.run_s)
    # state 0 is a corner of the 16 cm grid: outside the 12 cm demo range
    assert [e["in_demo_range"] for e in res.episodes] == [False, False]
    assert res.success_by_region == {
        e["condition"]: {"demo_range": None, "outer_ring": float(e["success"])} for e in res.episodes
    }
    fo = res.first_obs
    assert fo["occluded"].tolist() == [False, True]
    mask = np.asarray(env.occlusion_mask)  # (2, H, W)
    diff = np.any(fo["rgb"][0] != fo["rgb"][1], axis=-1)  # (2, H, W)
    assert diff.any(), "the occlusion must change the image"
    assert not np.any(diff & ~mask), "occluded images differ from normal ones only inside the mask"
    assert np.all(fo["rgb"][1][mask] == 0)
    for k in ("saliency", "proprio", "tactile"):
        np.testing.assert_array_equal(fo[k][0], fo[k][1], err_msg=k)


def test_video_frames_and_outputs(result, tmp_path):
    lp, res = result
    for c in ("normal", "occluded"):
        rgb, sal = res.frames[c]
        assert rgb.shape == (1, 2, 2, 48, 48, 3) and rgb.dtype == np.uint8  # 5 // 2 frames
        assert sal.shape == (1, 2, 2, 48, 48)
    summary = E.write_outputs(str(tmp_path), lp, res)
    with open(tmp_path / "results.json") as f:
        data = json.load(f)
    assert data["success"] == res.success and len(data["episodes"]) == 2 and data["step"] == 1
    assert data["success_by_region"] == res.success_by_region and data["states"] == "all"
    assert data["compile_s"] == res.compile_s and data["run_s"] == res.run_s
    assert all("in_demo_range" in e for e in data["episodes"])
    md = (tmp_path / "results.md").read_text()
    assert "| DP | Ours (RGB-S) |" in md and summary["table_md"] in md
    assert "Demo range (normal / occluded) | Outer ring (normal / occluded) |" in md
    table, paired = md.split("\n\nPaired by state")
    assert table.rstrip().endswith(
        " - / - | "
        + " / ".join(f"{100 * res.success_by_region[c]['outer_ring']:.1f}" for c in ("normal", "occluded"))
        + " |"
    )
    # the two conditions paired by state (one state: at most one discordant pair, p = 1)
    (test,) = data["paired_tests"]
    assert (test["a"], test["b"], test["n"], test["p_value"]) == ("normal", "occluded", 1, 1.0)
    assert summary["paired_md"] in paired and "| normal | occluded | 1 |" in paired
    with Image.open(tmp_path / "success.png") as im:
        assert im.format == "PNG" and im.size[0] >= 300
    # the videos: H.264 mp4 decoded by PyAV, 5 // 2 frames, the 48 px cameras enlarged 4x under a
    # one-line caption, the recorded frames (saliency overlaid) inside
    assert sorted(os.listdir(tmp_path / "videos")) == ["normal_0.mp4", "occluded_0.mp4"]
    for c in ("normal", "occluded"):
        assert res.frame_success[c].shape == (1, 2) and res.frame_success[c].dtype == bool
        with av.open(str(tmp_path / "videos" / f"{c}_0.mp4")) as container:
            stream = container.streams.video[0]
            assert float(stream.average_rate) == 20.0 / res.video_every
            frames = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
        band = V.CAPTION_LINE_PX + 4
        assert len(frames) == 2 and frames[0].shape == (band + 192, 384, 3)
        rgb, sal = res.frames[c]
        caps = E.episode_captions(c, 2, res.video_every, res.num_steps, res.frame_success[c][0])
        want = V.episode_frames(rgb[0], sal[0], caps)
        for got, ref in zip(frames, want):
            assert V.psnr(got[band:], ref[band:]) > 28.0


def test_evaluate_run_demo_range(run, result, evaluator, tmp_path):
    """Demo-range states, through evaluate_run: the evaluator's compiled rollout is reused (no
    second compilation), the partial file exists after every batch and is gone once results.json is."""
    lp, _ = result
    out, seen = tmp_path / "ev", []

    def on_batch(episodes):
        seen.append((len(episodes), (out / E.PARTIAL_NAME).exists()))

    summary = E.evaluate_run(
        run,
        evaluator=evaluator,
        out_dir=str(out),
        episodes=1,
        steps=5,
        videos=1,
        video_every=2,
        progress=False,
        states="demo_range",
        on_batch=on_batch,
    )
    assert seen == [(2, True)] and not (out / E.PARTIAL_NAME).exists()
    data = json.loads((out / "results.json").read_text())
    assert data["compile_s"] == 0.0 and data["run_s"] > 0 and data["states"] == "demo_range"
    inner = set(select_eval_states(get_task("pick_place"), "demo_range").tolist())
    eps = data["episodes"]
    assert len(eps) == 2 and eps[0]["index"] == eps[1]["index"] and eps[0]["index"] in inner
    assert all(e["in_demo_range"] for e in eps)
    assert data["success_by_region"] == {
        e["condition"]: {"demo_range": float(e["success"]), "outer_ring": None} for e in eps
    }
    assert summary["success"] == {e["condition"]: float(e["success"]) for e in eps}


def test_occluded_after_touch_condition(run, result, evaluator, env_factory):
    """The third condition runs in the same compiled rollout (codes, not bools): not blacked out
    before a touch (none in 5 steps from a corner state), and evaluated through evaluate_run it
    goes to eval_<conditions>/, never replacing the run's own eval/."""
    from rgbs_jax.sim.env import OCCLUDE_AFTER_TOUCH, OCCLUDE_NEVER

    lp, _ = result
    env = env_factory("pick_place")
    res = E.evaluate_policy(
        lp,
        evaluator=evaluator,
        env=env,
        episodes=1,
        steps=5,
        videos=0,
        progress=False,
        states="all",
        conditions=("normal", "occluded_after_touch"),
    )
    assert res.compile_s == 0.0 and len(evaluator.rollouts) == 1  # nothing recorded: the first rollout serves
    assert [(e["condition"], e["index"]) for e in res.episodes] == [("normal", 0), ("occluded_after_touch", 0)]
    fo = res.first_obs
    assert fo["occlusion"].tolist() == [OCCLUDE_NEVER, OCCLUDE_AFTER_TOUCH] and fo["occluded"].tolist() == [
        False,
        False,
    ]
    np.testing.assert_array_equal(fo["rgb"][0], fo["rgb"][1])
    assert E.eval_dir_name(conditions=("occluded_after_touch",)) == "eval_occluded_after_touch"
    assert (
        E.eval_dir_name(random_shift=11, conditions=("occluded_after_touch",))
        == "eval_random_shift11px_occluded_after_touch"
    )
    before = sorted(os.listdir(run))
    cache = {"evaluator": evaluator}  # the dict callers kept before the Evaluator: still served
    summary = E.evaluate_run(
        run,
        env=env,
        episodes=1,
        steps=5,
        videos=0,
        progress=False,
        cache=cache,
        states="all",
        conditions=("normal", "occluded_after_touch"),
    )
    assert set(summary["success"]) == {"normal", "occluded_after_touch"}
    assert sorted(os.listdir(run)) == sorted({*before, "eval_normal_occluded_after_touch", "provenance.json"})
    assert "eval_normal_occluded_after_touch" in json.loads(open(os.path.join(run, "provenance.json")).read())
    assert json.loads(open(os.path.join(run, "eval_normal_occluded_after_touch", "results.json")).read())["episodes"]
    with pytest.raises(ValueError, match="eval.conditions"):
        C.EvalConfig(conditions=("normal", "occluded_late"))


def test_eval_request_fields_are_checked_and_resolved_from_the_config():
    """An EvalRequest refuses bad fields naming field and value, and takes what it leaves None from
    the run's EvalConfig (episodes and steps stay None where the config has none)."""
    for kw, match in (
        (dict(conditions=("normal", "normal")), r"EvalRequest\.conditions.*'normal', 'normal'"),
        (dict(conditions=()), "conditions=()"),
        (dict(states="middle"), "states='middle'"),
        (dict(episodes=0), "episodes=0"),
        (dict(steps=2.5), "steps=2.5"),
        (dict(seed=-1), "seed=-1"),
        (dict(videos=True), "videos=True"),
        (dict(video_every=0), "video_every=0"),
        (dict(random_shift=-3), "random_shift=-3"),
    ):
        with pytest.raises(ValueError, match=match):
            E.EvalRequest(**kw)
    ec = C.EvalConfig(episodes=5, conditions=("normal", "occluded_no_touch"), seed=4, videos=0)
    assert E.EvalRequest(steps=7, conditions=["occluded"]).resolved(ec) == E.EvalRequest(
        conditions=("occluded",), states="all", episodes=5, steps=7, seed=4, videos=0, video_every=2
    )
    assert E.EvalRequest().resolved(C.EvalConfig()).episodes is None
    env_kw, settings, request = E.split_options({"episodes": 3, "dtype": "bfloat16", "worlds": 4, "seed": None})
    assert env_kw == {"worlds": 4} and settings.dtype == "bfloat16" and request == E.EvalRequest(episodes=3)
    with pytest.raises(TypeError, match="unknown evaluation option 'episode'"):
        E.split_options({"episode": 3})


def test_table_markdown_rates():
    class Cfg:
        task = "pick_place"
        policy = type("P", (), {"head": "act", "fusion": "concat"})

    md = E.table_markdown(Cfg, {"normal": 0.5, "occluded": 0.25})
    assert md.splitlines()[-1] == "| ACT | Concat | 50.0 | 25.0 | 37.5 |"


def test_bad_input(run, env_factory):
    lp = ckpt.load_policy(run)
    env = env_factory("pick_place")
    with pytest.raises(ValueError, match="conditions"):
        E.evaluate_policy(lp, env=env, conditions=("dark",))
    with pytest.raises(ValueError, match="episodes must be in"):
        E.evaluate_policy(lp, env=env, episodes=1000)
    with pytest.raises(ValueError, match=r"episodes must be in \[1, 49\].*'demo_range'"):
        E.evaluate_policy(lp, env=env, episodes=50, states="demo_range")
    with pytest.raises(ValueError, match="states must be one of.*'middle'"):
        E.evaluate_policy(lp, env=env, states="middle")
    with pytest.raises(ValueError, match=r"eval\.states.*'middle'"):
        C.EvalConfig(states="middle")
    with pytest.raises(ValueError, match=r"eval\.states"):
        C.load_config("cpu", None, ["eval.states=middle"])
    with pytest.raises(ValueError, match="worlds=3"):
        E.evaluate_policy(lp, env=env, worlds=3)
    with pytest.raises(FileNotFoundError, match="neither a run directory"):
        ckpt.load_policy(os.path.dirname(run))


def test_int8_weights_evaluation_writes_its_own_directory(result, run, env_factory):
    """--int8-weights: the rollout runs the U-Net with int8 kernels (quantized once, not per step)
    on the same episodes, records its precision, and writes eval_int8/ beside the run's eval/."""
    lp, res = result
    assert E.eval_dir_name(dtype="bfloat16", inference_weights="int8") == "eval_bfloat16_int8"
    assert E.eval_dir_name(inference_weights="dtype") == "eval"
    before = sorted(os.listdir(run))
    summary = E.evaluate_run(
        run,
        env=env_factory("pick_place"),
        episodes=1,
        steps=5,
        videos=0,
        progress=False,
        states="all",
        inference_weights="int8",
    )
    assert sorted(os.listdir(run)) == sorted({*before, "eval_int8", "provenance.json"})
    assert "eval_int8" in json.loads(open(os.path.join(run, "provenance.json")).read())
    saved = json.loads(open(os.path.join(run, "eval_int8", "results.json")).read())
    assert saved["inference"] == {"dtype": "float32", "weights": "int8"}
    assert [(e["condition"], e["index"]) for e in saved["episodes"]] == [
        (e["condition"], e["index"]) for e in res.episodes
    ]
    assert set(summary["success"]) == set(res.success)


def test_occluded_no_touch_condition_is_paired_with_occluded(run, result, evaluator):
    """ "occluded_no_touch" runs in the same compiled rollout: occluded from the first frame, the env
    (and so first_obs, the recorded contacts) as under "occluded", only the policy's input flagged;
    and the two episodes of a state share their sampling noise: with no contact (zero touch either
    way) they plan the same first chunk, while another noise stream plans another. (The worlds'
    later states are compared with a tolerance elsewhere: two worlds of one batched MuJoCo Warp
    step with the same actions need not round alike.)"""
    from rgbs_jax.sim.env import OCCLUDE_FROM_START

    lp, _ = result
    (res,) = evaluator.run(
        [lp],
        E.EvalRequest(episodes=1, steps=5, videos=0, states="all", conditions=("occluded", "occluded_no_touch")),
        progress=False,
    )
    assert [(e["condition"], e["index"], e["no_touch"]) for e in res.episodes] == [
        ("occluded", 0, False),
        ("occluded_no_touch", 0, True),
    ]
    assert res.episodes[0]["success"] == res.episodes[1]["success"]
    fo = res.first_obs
    assert fo["occlusion"].tolist() == [OCCLUDE_FROM_START] * 2 and fo["occluded"].tolist() == [True, True]
    assert fo["no_touch"].tolist() == [False, True]
    for k in ("rgb", "saliency", "proprio", "tactile"):
        np.testing.assert_array_equal(fo[k][0], fo[k][1], err_msg=k)
    (test,) = E.paired_tests(res.episodes)
    assert (test["a"], test["b"], test["n"], test["a_only"], test["b_only"]) == (
        "occluded",
        "occluded_no_touch",
        1,
        0,
        0,
    )
    init = np.stack([get_task("pick_place").eval_states[0]] * 2).astype(np.float32)
    key = jax.random.PRNGKey(0)
    compiled = evaluator.rollout_for(5, (), 2, False, make=False).compiled
    same = np.asarray(compiled(lp.variables, init, [1, 1], key, None, [False, True], [4, 4])["first_chunk"])
    other = np.asarray(compiled(lp.variables, init, [1, 1], key, None, [False, False], [4, 5])["first_chunk"])
    noise_gap = np.abs(other[0] - other[1]).max()
    print(f"first chunk: same noise {np.abs(same[0] - same[1]).max():.3g}, other noise {noise_gap:.3g}")
    assert noise_gap > 1e-2, "the DP policy's actions must depend on its noise"
    np.testing.assert_allclose(same[0], same[1], rtol=0, atol=1e-5 * noise_gap)
    np.testing.assert_allclose(same[0], other[0], rtol=0, atol=1e-5 * noise_gap)  # stream 4, whatever the other world


class _TouchedEnv:
    """The env with a fixed touch added to every observation (a contact blob in the saliency maps,
    2 N on every tactile node), its physics unchanged: touch the policy can read from the first
    step, which 5 steps of the real env never give."""

    def __init__(self, env, saliency, tactile):
        self._env, self._sal, self._tac = env, saliency, tactile

    def __getattr__(self, name):
        return getattr(self._env, name)

    def _touched(self, s):
        return s.replace(
            obs={
                **s.obs,
                "saliency": jnp.maximum(s.obs["saliency"], self._sal),
                "tactile": s.obs["tactile"] + self._tac,
            }
        )

    def reset_to(self, init, occluded=False):
        return self._touched(self._env.reset_to(init, occluded))

    def step(self, s, action):
        return self._touched(self._env.step(s, action))


def _with_saliency_weights(variables, seed=1):
    """The RGB-S stem's saliency input slice (channel 3 of the 4-channel conv1 kernel) set to noise
    (it starts at zero: an RGB-S policy at initialization reads no touch)."""
    found = []

    def fill(path, x):
        name = jax.tree_util.keystr(path)
        if "conv1" in name and name.endswith("['kernel']") and x.ndim == 4 and x.shape[2] == 4:
            found.append(name)
            return x.at[:, :, 3].set(0.5 * jax.random.normal(jax.random.PRNGKey(seed), x[:, :, 3].shape, x.dtype))
        return x

    out = jax.tree_util.tree_map_with_path(fill, variables)
    assert found, "no 4-channel stem kernel in the RGB-S policy"
    return out


@pytest.mark.slow
def test_no_touch_and_saliency_shift_reach_the_policy_in_closed_loop(run, result, evaluator, env_factory, tmp_path):
    """With touch in every observation and an RGB-S policy that reads its saliency channel: the
    "occluded_no_touch" world acts otherwise than the "occluded" one of the same state and noise,
    and exactly as the policy on the real env (zero touch), while its env state still holds the
    touch; Table 4's per-episode shift under occlusion changes the actions too, and evaluate
    records such an evaluation as occluded and shifted (eval_random_shift<PX>px_<conditions>)."""
    lp, _ = result
    env = env_factory("pick_place")
    blob = np.zeros((2, env.image_size, env.image_size), np.float32)
    blob[:, 16:30, 18:32] = 0.8
    touched = _TouchedEnv(env, jnp.asarray(blob), jnp.full((44,), 2.0, jnp.float32))
    pc = lp.policy_config.with_sampler(lp.config.eval.sampler, lp.config.eval.num_inference_steps)
    roll = E.make_rollout(touched, Policy(pc), lp.config, lp.normalizer, 5, (0,), 5, per_episode_shift=True)
    v = _with_saliency_weights(lp.variables)
    init = np.stack([get_task("pick_place").eval_states[0]] * 2).astype(np.float32)
    key = jax.random.PRNGKey(0)
    compiled = roll.compile(v, init, [1, 1], key)

    def first_chunk(**kw):  # the actions planned at step 0, before the worlds' physics can diverge
        out = jax.device_get(compiled(v, init, [1, 1], key, **kw))
        return np.asarray(out["first_chunk"]), out["first_obs"]

    paired, first = first_chunk(no_touch=[False, True], noise_id=[0, 0])
    touch_gap = np.abs(paired[0] - paired[1]).max()
    plain_compiled = evaluator.rollout_for(5, (), 2, False, make=False).compiled
    plain = np.asarray(plain_compiled(v, init, [1, 1], key, None, [False, False], [0, 0])["first_chunk"])
    err = np.abs(paired[1] - plain[0]).max()
    print(f"occluded vs occluded_no_touch {touch_gap:.3g}; no_touch vs zero touch {err:.3g}")
    assert touch_gap > 1e-3, "the policy must act on touch for this test to mean anything"
    assert err <= 1e-4 * touch_gap
    for k in ("saliency", "tactile"):  # the env state keeps the touch in both worlds
        np.testing.assert_array_equal(first[k][0], first[k][1], err_msg=k)
    assert float(np.min(first["tactile"])) >= 2.0
    shifted, _ = first_chunk(shift=[[0, 0], [7, -5]], noise_id=[0, 0])
    np.testing.assert_allclose(shifted[0], paired[0], rtol=0, atol=1e-4 * touch_gap)
    assert np.abs(shifted[1] - shifted[0]).max() > 1e-3, "the shifted maps must reach the occluded policy"

    on_touched = E.Evaluator.for_policies([lp], env=touched)
    on_touched.add_rollout(roll, compiled)
    summary = E.evaluate_run(
        run,
        evaluator=on_touched,
        out_dir=str(tmp_path / "ev"),
        episodes=1,
        steps=5,
        videos=0,
        progress=False,
        states="all",
        conditions=("occluded", "occluded_no_touch"),
        random_shift=7,
    )
    assert summary["compile_s"] == 0.0 and len(on_touched.rollouts) == 1
    saved = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert saved["random_shift"] == 7 and set(saved["success"]) == {"occluded", "occluded_no_touch"}
    d = list(E.episode_shift(lp.config.eval.seed, 0, 7))
    assert [(e["condition"], e["shift"], e["no_touch"]) for e in saved["episodes"]] == [
        ("occluded", d, False),
        ("occluded_no_touch", d, True),
    ]
    assert [(t["a"], t["b"]) for t in saved["paired_tests"]] == [("occluded", "occluded_no_touch")]
    assert summary["paired_md"]
    assert E.eval_dir_name(random_shift=7, conditions=("occluded",)) == "eval_random_shift7px_occluded"
    # a rollout that shifts the maps never serves an evaluation without shifts (nor the converse)
    assert roll.serves(5, (), 2, True, 1) and not roll.serves(5, (), 2, False, 1)
    assert on_touched.rollout_for(5, (), 2, False, make=False) is None


def test_node_saliency_maps_are_what_a_nodes_run_trained_on(env_factory):
    """A `data.saliency_source = "nodes"` policy sees in the rollout (`node_saliency_maps`) the maps
    the trainer rendered for it: `window_saliency` over `lerobot.node_contacts` of the same joints
    and readings, in the env's cameras."""
    from rgbs_jax.data import lerobot
    from rgbs_jax.observation import window_saliency

    env = env_factory("pick_place")
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.3, 0.3, (2, 22)).astype(np.float32)
    tactile = rng.uniform(0.0, 3.0, (2, 44)).astype(np.float32)
    tactile[0, :4] = -0.2  # clipped at 0 in both
    got = np.asarray(jax.jit(E.node_saliency_maps(env))({"proprio": q, "tactile": tactile}))
    nc = lerobot.node_contacts(lerobot.task_chain("pick_place"), q, tactile)
    cams = {k: np.asarray(getattr(env.cameras, k))[None] for k in ("K", "R", "t")}
    want = window_saliency(
        {k: nc[k][None] for k in ("contact_pos", "contact_mag", "contact_mask")},
        cams,
        env.tactile.saliency_config,
        env.image_size,
    )[0]
    assert got.shape == (2, 2, env.image_size, env.image_size) and got.max() > 0.1
    np.testing.assert_allclose(got, np.asarray(want), atol=1e-5)


@pytest.mark.slow
def test_a_nodes_run_evaluates_through_node_saliency(tmp_path, env_factory):
    """A `data.saliency_source = "nodes"` run's rollout (node maps in place of the env's) compiles
    and runs; its recorded frames are those maps: all zero while no node reads a force, as the
    first steps of an episode (the maps' values are `test_node_saliency_maps_...`'s)."""
    ds = str(write_dataset(tmp_path / "demos.zarr"))
    cfg = tiny_cfg(
        tmp_path, ds, "eval.sampler=ddim", "eval.num_inference_steps=2", "data.saliency_source=nodes", name="evn"
    )
    lp = ckpt.load_policy(make_checkpoint(cfg, ds))
    assert lp.config.data.saliency_source == "nodes"
    res = E.evaluate_policy(
        lp,
        env=env_factory("pick_place"),
        episodes=1,
        steps=2,
        videos=1,
        video_every=1,
        progress=False,
        states="all",
        conditions=("normal", "occluded"),
    )
    rgb, sal = res.frames["normal"]
    assert rgb.shape[:2] == (1, 2) and sal.shape == (1, 2, 2, 48, 48)
    assert float(res.first_obs["tactile"].max()) == 0.0 and int(sal.max()) == 0
    assert set(res.success) == {"normal", "occluded"} and res.frame_success["normal"].shape == (1, 2)
