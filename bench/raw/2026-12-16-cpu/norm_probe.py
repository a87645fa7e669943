"""Archived one-off probe (session 5): its output here (norm_probe.jsonl) was made at commit 6edf755, from bench/norm_probe.py; the package has changed since.

Probe: GroupNorm against frozen BatchNorm for encoders trained from random weights (issue 13,
item 5), measured by the open-loop action error.

    python bench/raw/2026-12-16-cpu/norm_probe.py DATASET [STEPS] [OUT_DIR]

Trains the CPU preset (DP + RGB-S, 64 px, width-16 ResNet-18) on DATASET (e.g. the default job's
runs/data/pick_place_64px.zarr: 23 training episodes + 1 held out) twice, with
`policy.fusion_config.norm` = "group" and = "batch" (frozen statistics: with random weights that
is a fixed per-channel affine map, no normalization), same seed, same steps, and prints the
open-loop MAE on 64 training windows and on the held-out episode every STEPS / 4 steps, beside the
mean-action predictor's. One JSON line per run ("ROW ...").
"""
import csv
import json
import os
import sys
import tempfile
import time

from rgbs_jax import train as T
from rgbs_jax.config import load_config


def main(argv):
    dataset = argv[0]
    steps = int(argv[1]) if len(argv) > 1 else 1000
    out = argv[2] if len(argv) > 2 else tempfile.mkdtemp()
    for norm in ("group", "batch"):
        cfg = load_config("cpu", sets=[f"runs_dir={out}", f"name=norm_{norm}", f"data.dataset={dataset}",
                                       f"policy.fusion_config.norm={norm}", f"train.steps={steps}",
                                       f"train.open_loop_every={steps // 4}", f"train.save_every={steps}"])
        t0 = time.time()
        T.train(cfg, run_eval=False, export=False, progress=False)
        rows = [r for r in csv.DictReader(open(os.path.join(cfg.run_dir, "metrics.csv")))
                if r.get("val/open_loop_mae_train")]
        print("ROW", json.dumps({
            "norm": norm, "steps": steps, "s": round(time.time() - t0, 1),
            "curve": [{"step": int(r["step"]), "loss": float(r["train/loss_mean"]),
                       "ol_train": float(r["val/open_loop_mae_train"]),
                       "ol_heldout": float(r["val/open_loop_mae_heldout"]),
                       "mean_train": float(r["val/mean_action_mae_train"]),
                       "mean_heldout": float(r["val/mean_action_mae_heldout"])} for r in rows]}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
