"""train.make_open_loop_error on one checkpoint, the training's own fixed windows (seed train.seed),
to reproduce its val/touch_effect_train, then the same windows through probe-style calls.

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session21/s21-act/repro_touch_effect.py RUN STEP
"""
import sys

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import train as T
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.policy import Policy

lp = ckpt.load_policy(sys.argv[1], step=int(sys.argv[2]))
cfg = lp.config
_, norm, dd = T.load_data(cfg, cfg.data.dataset, lp.normalizer)
ids = jnp.asarray(T.open_loop_window_ids(dd, cfg.train.open_loop_windows, cfg.train.seed))
rng = jax.random.PRNGKey(cfg.train.seed + 7)
m = jax.device_get(T.make_open_loop_error(cfg)(lp.variables, dd, norm, ids, T.mean_action(dd, norm), rng))
print({k: round(float(v), 4) for k, v in m.items()})
policy = Policy(lp.policy_config)
raw = gather_windows(dd, ids, norm)


@jax.jit
def two(raw, rng):
    b = T.batch_from_windows(raw, cfg, rng, train=False)
    g = policy.encode(lp.variables, b["obs"])
    return (policy.sample_from_condition(lp.variables, g, b["obs"]["proprio"], rng),
            policy.predict_full_chunk(lp.variables, b["obs"], rng), g)


a, b, g = two(raw, rng)
a0, b0, g0 = two(T.remove_touch(raw, norm), rng)
f = lambda x, y: float(jnp.mean(jnp.abs(x - y)))  # noqa: E731
print(f"same obs: |sample_from_condition - predict_full_chunk| {f(a, b):.4g}; touch removed: |pred - pred0| {f(a, a0):.4g}, "
      f"|g - g0| {f(g, g0):.4g}; max |pred| {float(jnp.abs(a).max()):.3g}, max |pred0| {float(jnp.abs(a0).max()):.3g}")
