"""Live visual-encoder output units at initialization (step 0) of the CPU preset's DP + RGB-S,
counted as the training loop counts them (`train.OpenLoop`, 64 training windows).

    PYTHONPATH=. python bench/raw/2026-12-17-cpu-session17/alive_at_init.py DATASET SEED...
"""
import sys

import jax

from rgbs_jax import config as C
from rgbs_jax import train as T
from rgbs_jax.policy import Policy

dataset, seeds = sys.argv[1], [int(s) for s in sys.argv[2:]]
for seed in seeds:
    cfg = C.load_config(preset="cpu", sets=[f"data.dataset={dataset}", f"train.seed={seed}"])
    _, normalizer, dd = T.load_data(cfg, dataset)
    mesh = T.make_mesh(None)
    state, _ = T.init_train_state(cfg, Policy(cfg.policy_config), dd, normalizer, jax.random.PRNGKey(seed))
    ol = T.OpenLoop(cfg, dd, None, normalizer, mesh)(T.variables_of(state.ema, state.extra))
    print(seed, {k: v for k, v in ol.items() if "alive" in k or "units" in k or "open_loop_mae" in k})
