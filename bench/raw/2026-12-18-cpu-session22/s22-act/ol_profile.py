"""Open-loop error of a checkpoint by episode phase and by position in the chunk, on every window of
the held-out episode(s) (and 256 training windows), EMA weights, z = 0 for ACT, normalized units.
The phases are the perfect-aim pick_place expert's (`experts/pick_place.py`, nominal durations; the
jitter moves them by a few steps). Also the hold baseline (repeat the action of frame t - 1).

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session22/s22-act/ol_profile.py RUN STEP [DATASET]
"""
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax import checkpoint as ckpt
from rgbs_jax.data import load_dataset
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.policy import Policy
from rgbs_jax.training.batch import batch_from_windows
from rgbs_jax.training.data import device_dataset

PHASES = (("pregrasp", 30), ("descend", 22), ("close", 12), ("settle", 4), ("lift", 20),
          ("carry", 34), ("lower", 14), ("release", 10), ("retreat", 16), ("hold", 999))
run, step = sys.argv[1], int(sys.argv[2])
lp = ckpt.load_policy(run, step=step)
cfg = lp.config
path = sys.argv[3] if len(sys.argv) > 3 else cfg.dataset_path
ds = load_dataset(path)
n_val = cfg.data.val_episodes
pc = lp.policy_config
policy = Policy(pc.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps))
norm = lp.normalizer


@jax.jit
def predict(variables, dd, ids, rng):
    raw = gather_windows(dd, ids, norm)
    batch = batch_from_windows(raw, cfg, rng, train=False)
    pred = policy.predict_full_chunk(variables, batch["obs"], rng)
    start = dd.episode_start[raw["episode"]]
    prev = norm.normalize("action", dd.data["action"][jnp.maximum(start + raw["step"] - 1, start)])
    return pred, batch["action"], prev, raw["step"], raw["is_pad"]


def profile(dd, ids):
    out = []
    for i in range(0, len(ids), 64):
        out.append(jax.device_get(predict(lp.variables, dd, jnp.asarray(ids[i:i + 64]), jax.random.PRNGKey(7))))
    pred, act, prev, t, pad = (np.concatenate(x) for x in zip(*out))
    s, e = pc.action_start, pc.action_start + pc.n_action_steps
    err = np.abs(pred - act)                      # (N, H, A)
    hold = np.abs(prev[:, None] - act)
    ends = np.cumsum([d for _, d in PHASES])
    phase = np.searchsorted(ends, t, side="right")
    res = {"windows": int(len(ids)), "mae": float(err.mean()), "hold_mae": float(hold.mean()),
           "mae_executed": float(err[:, s:e].mean()), "hold_mae_executed": float(hold[:, s:e].mean()),
           "mae_by_position": [round(float(x), 4) for x in err.mean(axis=(0, 2))],
           "by_phase": {}}
    for k, (name, _) in enumerate(PHASES):
        m = phase == k
        if m.any():
            res["by_phase"][name] = {"n": int(m.sum()), "mae_exec": round(float(err[m, s:e].mean()), 4),
                                     "hold_exec": round(float(hold[m, s:e].mean()), 4),
                                     "max_joint_mae_exec": round(float(err[m, s:e].mean(axis=(0, 1)).max()), 4)}
    return res


held = device_dataset(cfg, ds, np.arange(ds.num_episodes - n_val, ds.num_episodes))
train = device_dataset(cfg, ds, np.arange(ds.num_episodes - n_val))
rng = np.random.default_rng(0)
out = {"run": run, "step": lp.step, "head": cfg.policy.head, "dataset": path,
       "heldout": profile(held, np.arange(held.num_windows)),
       "train": profile(train, np.sort(rng.choice(train.num_windows, 256, replace=False)))}
print(json.dumps(out))
