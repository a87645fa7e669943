"""Learning checks: every head, with the vision and RGB-S fusions, learns a few recorded windows.

Training through the real job (`train.train`: on-device sampling, saliency rendered from the stored
contacts, augmentation, EMA) on a small recorded dataset must drive the open-loop action error of
the sampled chunks on those windows (the `val/open_loop_mae_train` metric, EMA weights) well below
the error of predicting the mean action: under 25 % of it. Shapes and finiteness are not enough:
freshly initialised weights score about 1.4x the mean predictor here (0.74 against 0.54).
"""

import csv
import math
import os

import pytest
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import train as T

# Steps and optimiser per head. ACT's small post-norm transformer needs ~1000 steps with a
# clipped gradient (H200: open-loop MAE 0.346 of the mean action's 0.478 after 300 steps at lr 1e-3,
# 0.058 after 1000, 0.032 after 1000 with grad_clip 1; bench/raw/2026-12-15-h200-learn/act.log).
RECIPE = {
    "dp": (300, ["optim.lr=1e-3"]),
    "bc_mlp": (300, ["optim.lr=1e-3"]),
    "act": (900, ["optim.lr=1e-3", "optim.grad_clip=1.0"]),
}
# Every head with both fusions; two of the six (~130 s each on the 2-core CPU) are `slow`, so the
# default run still covers each head and each fusion with DP and ACT (CI time, bench/RESULTS.md).
SLOW_CASES = {("dp", "vision"), ("act", "rgbs")}
CASES = [
    pytest.param(head, fusion, marks=[pytest.mark.slow] if (head, fusion) in SLOW_CASES else [])
    for head in ("dp", "act", "bc_mlp")
    for fusion in ("vision", "rgbs")
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    # 2 episodes of 12 and 13 frames at 40 px: 26 windows of the tiny DP (T_o 2, horizon 8).
    return str(write_dataset(tmp_path_factory.mktemp("learn") / "demos.zarr", image_size=40, episodes=2, length=12))


def _last_row(run_dir):
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    return rows[0], rows[-1]


@pytest.mark.parametrize("head,fusion", CASES)
def test_policy_learns_recorded_windows(tmp_path, dataset, head, fusion):
    steps, optim = RECIPE[head]
    cfg = tiny_cfg(
        tmp_path,
        dataset,
        f"train.steps={steps}",
        "train.batch_size=16",
        f"train.log_every={steps // 3}",
        f"train.save_every={steps}",
        f"train.open_loop_every={steps}",
        "train.open_loop_windows=32",
        "data.val_episodes=0",
        "optim.warmup_steps=30",
        "optim.ema_decay=0.99",
        *optim,
        head=head,
        fusion=fusion,
        image_size=40,
        name=f"{head}_{fusion}",
    )
    out = T.train(cfg, run_eval=False, export=False, progress=False)
    assert out["step"] == steps
    first, last = _last_row(cfg.run_dir)
    err, base = float(last["val/open_loop_mae_train"]), float(last["val/mean_action_mae_train"])
    print(
        f"{head} + {fusion}: open-loop MAE {err:.4f}, mean action {base:.4f}, "
        f"loss {float(first['train/loss_mean']):.4f} -> {float(last['train/loss_mean']):.4f}"
    )
    assert float(last["train/loss_mean"]) < 0.5 * float(first["train/loss_mean"])
    assert err < 0.25 * base, (err, base)
    # the touch effect is logged for the policy that reads touch, and only for it
    assert ("val/touch_effect_train" in last) == (fusion != "vision")
    if fusion != "vision":
        assert math.isfinite(float(last["val/touch_effect_train"])), last["val/touch_effect_train"]
