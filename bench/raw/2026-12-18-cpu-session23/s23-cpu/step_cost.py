"""CPU seconds per training step of the CPU preset (DP + RGB-S, pick_place) with the encoders'
spatial softmax on layer4 (the preset) and on layer3 (`policy.fusion_config.last_stage`), in one
process, one after the other: the compiled step of `rgbs_jax.train` (`train._build`), 3 warm-up
steps, then N timed steps; process CPU time (`time.process_time`, all threads) and wall time.

    python step_cost.py DATASET [N] [SETTING=VALUE ...]
"""

import sys
import time

import jax

from rgbs_jax import train as T
from rgbs_jax.config import load_config

dataset, n = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 40
for last in ("layer4", "layer3"):
    cfg = load_config(
        "cpu",
        None,
        [f"data.dataset={dataset}", "train.seed=1", f"policy.fusion_config.last_stage={last}"] + sys.argv[3:],
    )
    _, normalizer, dd = T.load_data(cfg, dataset)
    mesh = T.make_mesh(None)
    dd, normalizer = T.replicate(dd, mesh), T.replicate(normalizer, mesh)
    c0, w0 = time.process_time(), time.time()
    _, init_host, step_fn = T._build(cfg, dd, normalizer, mesh)
    state = T.replicate(init_host, mesh)
    for _ in range(3):
        state, m = step_fn(state, dd, normalizer)
    jax.block_until_ready(m["train/loss"])
    c1, w1 = time.process_time(), time.time()
    for _ in range(n):
        state, m = step_fn(state, dd, normalizer)
    jax.block_until_ready(m["train/loss"])
    c2, w2 = time.process_time(), time.time()
    print(
        f"last_stage={last}: build + compile + 3 steps {c1 - c0:.1f} CPU-s ({w1 - w0:.1f} s wall); "
        f"{n} steps {(c2 - c1) / n:.3f} CPU-s per step ({(w2 - w1) / n:.3f} s wall per step)",
        flush=True,
    )
