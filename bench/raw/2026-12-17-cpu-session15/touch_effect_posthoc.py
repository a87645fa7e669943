"""val/touch_effect_{train,heldout} of existing runs, computed as training logs it (`train.OpenLoop`
on the EMA weights of the latest checkpoint, the run's own open-loop windows and key), for runs
trained before the metric existed (session 14's CPU-preset policies).

    PYTHONPATH=. python bench/raw/2026-12-17-cpu-session15/touch_effect_posthoc.py RUN_DIR...
"""

import json
import sys

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import train as T


def main(run_dirs):
    mesh = T.make_mesh()
    for run in run_dirs:
        loaded = ckpt.load_policy(run)
        cfg = loaded.config
        ds, normalizer, dd = T.load_data(cfg, cfg.dataset_path, loaded.normalizer)
        dd, normalizer = T.replicate(dd, mesh), T.replicate(normalizer, mesh)
        ol = T.OpenLoop(cfg, dd, T.heldout_dataset(cfg, ds), normalizer, mesh)
        m = ol(T.replicate(loaded.variables, mesh))
        print(json.dumps({"run": run, "step": loaded.step, "fusion": cfg.policy.fusion,
                          "saliency": cfg.saliency.mode, **m}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
