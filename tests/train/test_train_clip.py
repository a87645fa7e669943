"""The ``clip`` fusion's two stages in the training job (App. D): `python -m rgbs_jax.train` with
fusion=clip first trains VT-CLIP on the run's own windows (`training.vtclip.pretrain_vtclip`), then hands the
encoders to the policy, where they stay frozen; a resumed run does not train stage 1 again."""

import csv
import json
import os

import jax
import numpy as np
import pytest
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import train as T
from rgbs_jax.config import config_diffs, load_config, resolve_stored
from rgbs_jax.training import job as training_job


@pytest.fixture(scope="module")
def clip_run(tmp_path_factory):
    """A clip run of 20 stage-1 steps, trained 2 of 4 policy steps, then resumed to 4; every
    stage 1 it ran is recorded."""
    root = tmp_path_factory.mktemp("clip")
    dataset = str(write_dataset(root / "demos.zarr"))
    cfg = tiny_cfg(root, dataset, "train.clip_pretrain_steps=20", "train.log_every=5", fusion="clip", name="c")
    stage1 = []
    real = training_job.pretrain_vtclip  # looked up where the job calls it

    def recording(*args, **kwargs):
        out = real(*args, **kwargs)
        stage1.append(jax.device_get(out))
        return out

    training_job.pretrain_vtclip = recording
    try:
        T.train(cfg, stop_after=2, run_eval=False, export=False, progress=False)
        T.train(cfg, run_eval=False, export=False, progress=False)
    finally:
        training_job.pretrain_vtclip = real
    return cfg, dataset, stage1


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_stage1_learns_and_logs(clip_run):
    cfg, _, stage1 = clip_run
    assert len(stage1) == 1, "the resumed run trained stage 1 again"
    with open(os.path.join(cfg.run_dir, "vtclip", "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [5, 10, 15, 20]
    loss = [float(r["pretrain/loss"]) for r in rows]
    assert loss[-1] < loss[0], loss  # the CLIP loss falls on the training windows
    held = rows[-1]
    assert float(held["pretrain/heldout_loss_chance"]) == pytest.approx(np.log(256), rel=1e-6)
    assert 0.0 < float(held["pretrain/heldout_top1_chance"]) <= 1.0
    with open(os.path.join(cfg.run_dir, "vtclip", "summary.json")) as f:
        summary = json.load(f)
    assert summary["steps"] == 20 and summary["pretrain/loss"] == pytest.approx(loss[-1])


def test_policy_holds_the_stage1_encoders_frozen(clip_run):
    """The final checkpoint's VT-CLIP encoders (EMA weights) are exactly stage 1's after 4 policy
    steps (2 of them after a resume), and the step-2 checkpoint's are the same."""
    cfg, _, stage1 = clip_run
    pre = stage1[0]["params"]
    lp = ckpt.load_policy(cfg.run_dir)
    assert lp.step == 4
    held = lp.variables["fusion"]["params"]["vtclip"]
    assert {"tactile", "vision"} <= set(held) and "vision_head" not in held  # the heads stay behind
    for name in ("vision", "tactile"):
        for a, b in zip(_leaves(held[name]), _leaves(jax.tree_util.tree_map(lambda x: x[0], pre[name]))):
            np.testing.assert_array_equal(a, b)
    # frozen through training: step 2's checkpoint holds the same encoders, while the head moved
    lp2 = ckpt.load_policy(os.path.join(cfg.run_dir, "checkpoints", "2"))
    assert lp2.step == 2
    for a, b in zip(_leaves(lp2.variables["fusion"]["params"]["vtclip"]), _leaves(held)):
        np.testing.assert_array_equal(a, b)
    assert any(
        not np.array_equal(a, b)
        for a, b in zip(_leaves(lp2.variables["head"]["params"]), _leaves(lp.variables["head"]["params"]))
    )


def test_clip_pretrain_config_fields():
    cfg = load_config("cpu", None, ["policy.fusion=clip"])
    assert cfg.train.clip_pretrain_steps == 500
    assert load_config("gpu", None, ["policy.fusion=clip"]).train.clip_pretrain_steps == 1000
    for bad, field in (
        ("train.clip_pretrain_steps=-1", "train.clip_pretrain_steps"),
        ("train.clip_pretrain_lr=0", "train.clip_pretrain_lr"),
    ):
        with pytest.raises(ValueError, match=field):
            load_config("cpu", None, ["policy.fusion=clip", bad])


def test_runs_stored_before_the_stage1_fields_still_resume():
    """A CPU-preset run stored before train.clip_pretrain_* existed resolves them to the class
    defaults (5000), not the preset's 500: that is no difference for a fusion without stage 1,
    and one for clip (such a run trained its policy on random frozen encoders)."""
    for fusion, differs in (("rgbs", False), ("clip", True)):
        new = load_config("cpu", None, [f"policy.fusion={fusion}"]).to_dict()
        old = json.loads(json.dumps(new))
        for k in ("clip_pretrain_steps", "clip_pretrain_lr"):
            del old["train"][k]
        diffs = config_diffs(resolve_stored(old), new)
        assert bool(diffs) == differs, (fusion, diffs)
        if differs:
            assert diffs == ["train.clip_pretrain_steps: 5000 -> 500"]
