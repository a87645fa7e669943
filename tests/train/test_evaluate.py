"""Batched jitted evaluation: 2 worlds (one normal, one occluded) of the shared 48 px env for a few
steps, observations, outputs, bad input."""

import json
import os

import numpy as np
import pytest
from PIL import Image
from rgbs_train_testutil import make_checkpoint, tiny_cfg, write_dataset

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import evaluate as E


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("evalrun")
    ds = str(write_dataset(tmp / "demos.zarr"))
    cfg = tiny_cfg(tmp, ds, "eval.sampler=ddim", "eval.num_inference_steps=2", name="ev")
    return make_checkpoint(cfg, ds)


@pytest.fixture(scope="module")
def result(run, env_factory):
    lp = ckpt.load_policy(run)
    return lp, E.evaluate_policy(lp, env=env_factory("pick_place"), episodes=1, steps=5, videos=1,
                                 video_every=2, progress=False)


def test_both_conditions_in_one_rollout(result, env_factory):
    lp, res = result
    env = env_factory("pick_place")
    assert set(res.success) == {"normal", "occluded"}
    assert [(e["condition"], e["index"]) for e in res.episodes] == [("normal", 0), ("occluded", 0)]
    assert all(isinstance(e["success"], bool) for e in res.episodes)
    # simulator errors (failures) and solver-limit notes are kept per episode
    assert all(e["error"] == 0 and isinstance(e["solver_limited"], bool) for e in res.episodes)
    assert res.num_steps == 5 and res.env_steps_per_s > 0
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
        assert rgb.shape == (1, 2, 2, 48, 48, 3) and rgb.dtype == np.uint8   # 5 // 2 frames
        assert sal.shape == (1, 2, 2, 48, 48)
    summary = E.write_outputs(str(tmp_path), lp, res)
    with open(tmp_path / "results.json") as f:
        data = json.load(f)
    assert data["success"] == res.success and len(data["episodes"]) == 2 and data["step"] == 1
    md = (tmp_path / "results.md").read_text()
    assert "| DP | Ours (RGB-S) |" in md and summary["table_md"] in md
    assert Image.open(tmp_path / "success.png").size == (360, 260)
    gif = Image.open(tmp_path / "videos" / "occluded_0.gif")
    assert gif.n_frames == 2 and gif.size == (96, 48)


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
    with pytest.raises(ValueError, match="worlds=3"):
        E.evaluate_policy(lp, env=env, worlds=3)
    with pytest.raises(FileNotFoundError, match="neither a run directory"):
        ckpt.load_policy(os.path.dirname(run))
