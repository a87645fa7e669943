"""`rgbs_jax.pretrain`: frames and labels, a few training steps on a tiny size, the checkpoint."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np
import pytest

from rgbs_jax import pretrain
from rgbs_jax.checkpoint import CheckpointError


@pytest.mark.slow  # renders 20 scenes and trains a ResNet-18: 200 s on the loaded 2-core CPU
def test_pretrain_tiny_error_falls_and_checkpoint_round_trips(tmp_path):
    cfg = pretrain.PretrainConfig(
        image_size=40, scenes=10, steps=60, batch_size=16, lr=1e-3, tasks=("pick_place", "rotate_cross"), held_out=0.2
    )
    data = pretrain.make_dataset(cfg, progress=False)
    n = 2 * cfg.scenes
    assert data["rgb"].shape == (n, 2, 40, 40, 3) and data["rgb"].dtype == np.uint8
    assert data["uv"].shape == (n, 2, len(pretrain.KEYPOINT_NAMES), 2)
    assert data["held_out"].sum() == 2 * 2 and set(data["task"]) == {0, 1}
    # Random looks and poses: the frames of one task differ from scene to scene.
    assert np.abs(data["rgb"][0].astype(int) - data["rgb"][1]).mean() > 5
    # The object (on the table, in the workspace) is in view of both cameras.
    assert data["inside"][:, :, 0].all()
    trunk, result = pretrain.pretrain(cfg, data, progress=False, log_every=20)
    (_, first), (_, last) = result["curve"][0], result["curve"][-1]
    assert last < 0.5 * first, result["curve"]
    assert result["steps_trained"] == cfg.steps and not result["stopped_by_time"]
    # A wall-time budget stops the training early (the first step, compiled, exceeds it) and says so.
    _, early = pretrain.pretrain(dataclasses.replace(cfg, steps=5), data, progress=False, max_seconds=1e-9)
    assert early["steps_trained"] == 1 and early["stopped_by_time"], early
    assert result["heldout_px"] > 0 and result["heldout_mean_predictor_px"] > 0
    out = pretrain.save_trunk(tmp_path / "t", trunk, cfg, result)
    assert not (tmp_path / "t.tmp").exists()
    back, meta = pretrain.load_trunk(out)
    assert meta["trunk"] == {"width": 16, "norm": "group", "in_channels": 3}
    assert meta["pretrain"]["image_size"] == 40 and meta["result"]["heldout_px"] == result["heldout_px"]
    for a, b in zip(jax.tree_util.tree_leaves(back["params"]), jax.tree_util.tree_leaves(trunk["params"]["trunk"])):
        np.testing.assert_array_equal(a, b)
    # Rewriting the same directory replaces it whole.
    pretrain.save_trunk(out, trunk, cfg, {"heldout_px": 1.0})
    assert pretrain.read_trunk_config(out)["result"] == {"heldout_px": 1.0}
    meta_path = out / pretrain.CONFIG_FILE
    meta_path.write_text(json.dumps({**json.loads(meta_path.read_text()), "result": {}}))
    with pytest.raises(CheckpointError, match="config.json"):
        pretrain.load_trunk(out)


def test_pretrain_config_errors(tmp_path):
    with pytest.raises(ValueError, match="PretrainConfig.norm"):
        pretrain.PretrainConfig(norm="batch")
    with pytest.raises(ValueError, match="PretrainConfig.tasks"):
        pretrain.PretrainConfig(tasks=("stack",))
    with pytest.raises(ValueError, match="PretrainConfig.width"):
        pretrain.PretrainConfig(width=24)
    with pytest.raises(FileNotFoundError, match="python -m rgbs_jax.pretrain"):
        pretrain.load_trunk(tmp_path / "none")


def test_ensure_rgb_init_names_the_command_or_passes_through(tmp_path):
    from rgbs_jax.config import load_config

    def cfg(value):
        return load_config("cpu", sets=[f"runs_dir={tmp_path}", f"policy.fusion_config.rgb_init={value}"])

    assert pretrain.ensure_rgb_init(cfg("random")) is None
    with pytest.raises(FileNotFoundError, match="python -m rgbs_jax.pretrain --image-size 64 --width 16"):
        pretrain.ensure_rgb_init(cfg(f"pretrained:{tmp_path / 'elsewhere'}"))
    (tmp_path / "made").mkdir()
    assert pretrain.ensure_rgb_init(cfg(f"pretrained:{tmp_path / 'made'}")) == str(tmp_path / "made")
    c = cfg(f"pretrained:{pretrain.default_trunk_dir(str(tmp_path), 64, 16)}")
    assert c.to_dict()["policy"]["fusion_config"]["rgb_init"].endswith("trunk_w16_group_64px")


def _square_frames(n: int, size: int, seed: int) -> dict:
    """Frames `make_dataset` would give, drawn here without a renderer: grey noise with one
    bright 6 px square per view, every keypoint at the square's centre (known exactly), so only
    a network that finds the square beats the mean predictor."""
    rng = np.random.default_rng(seed)
    P = len(pretrain.KEYPOINT_NAMES)
    rgb = rng.integers(60, 100, (n, 2, size, size, 3)).astype(np.uint8)
    centre = rng.uniform(6, size - 7, (n, 2, 2)).astype(np.float32)  # (u, v) per view
    for i in range(n):
        for c in range(2):
            u, v = np.round(centre[i, c]).astype(int)
            rgb[i, c, v - 3 : v + 3, u - 3 : u + 3] = 250
    uv = np.repeat(np.round(centre)[:, :, None] - 0.5, P, axis=2).astype(np.float32)
    held = np.zeros(n, bool)
    held[-n // 5 :] = True
    return dict(rgb=rgb, uv=uv, inside=np.ones((n, 2, P), bool), task=np.zeros(n, np.int32), held_out=held)


@pytest.mark.slow  # two ResNet-18 compilations (step, predict): 26 min at nice 10 under load 20-44
def test_pretrain_learns_keypoints_of_known_frames():
    """A few Adam steps on a tiny size: the loss falls and the held-out keypoint error ends below
    the mean predictor's (no renderer: the slow test renders)."""
    cfg = pretrain.PretrainConfig(
        image_size=36, crop_ratio=1.0, scenes=50, held_out=0.2, steps=150, batch_size=16, lr=2e-3, tasks=("pick_place",)
    )
    data = _square_frames(50, 36, seed=0)
    _, result = pretrain.pretrain(cfg, data, progress=False, log_every=50)
    (_, first), (_, last) = result["curve"][0], result["curve"][-1]
    assert last < 0.5 * first, result["curve"]
    assert result["steps_trained"] == 150 and not result["stopped_by_time"]
    assert result["heldout_px"] < 0.8 * result["heldout_mean_predictor_px"], result
    with pytest.raises(ValueError, match="max_seconds"):
        pretrain.pretrain(cfg, data, progress=False, max_seconds=0)
