"""Why ACT's `val/touch_effect` is ~4 normalized units (BC-MLP's ~0.001 with the same fusion): for
one checkpoint, 64 fixed training windows with a contact, the predicted chunk with touch, without
touch (`train.remove_touch`), and the size of what changed on the way (g, each head stage).

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session21/s21-act/probe_touch.py RUN STEP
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
policy = Policy(lp.policy_config)
ids = jnp.asarray(T.open_loop_window_ids(dd, 256, 0))
raw = gather_windows(dd, ids, norm)
contact = np.asarray(jnp.any(raw["obs"]["contact_mask"].reshape(ids.shape[0], -1), axis=1))
key = jax.random.PRNGKey(0)
v = lp.variables


@jax.jit
def parts(raw):
    b = T.batch_from_windows(raw, cfg, key, train=False)
    g = policy.encode(v, b["obs"])
    pred = policy.sample_from_condition(v, g, b["obs"]["proprio"], key)
    return g, pred, b["obs"]["proprio"]


g, pred, prop = parts(raw)
g0, pred0, prop0 = parts(T.remove_touch(raw, norm))
act = np.asarray(raw["action"])
for name, m in (("with contact", contact), ("no contact", ~contact)):
    if not m.any():
        continue
    d = lambda a, b: float(np.mean(np.abs(np.asarray(a)[m] - np.asarray(b)[m])))  # noqa: E731
    print(f"{name} ({m.sum()} windows): |g| {float(np.mean(np.abs(np.asarray(g)[m]))):.3f}, "
          f"|g - g_no_touch| {d(g, g0):.4f}, |proprio - proprio_no_touch| {d(prop, prop0):.4f}; "
          f"MAE to the demos: with touch {d(pred, act):.4f}, without {d(pred0, act):.4f}; "
          f"|pred - pred_no_touch| {d(pred, pred0):.4f}; max |pred| {float(np.abs(np.asarray(pred)[m]).max()):.2f}, "
          f"max |pred_no_touch| {float(np.abs(np.asarray(pred0)[m]).max()):.2f}")
# g's dims that change: which part of the condition moves
dg = np.abs(np.asarray(g) - np.asarray(g0))[contact].mean(axis=(0, 1))
top = np.argsort(dg)[::-1][:8]
print("g dims that change most:", [(int(i), round(float(dg[i]), 3), round(float(np.abs(np.asarray(g)[..., i]).mean()), 3)) for i in top],
      "of", g.shape[-1])
