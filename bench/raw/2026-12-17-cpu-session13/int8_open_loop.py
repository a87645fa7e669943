"""Open-loop effect of the inference precision on trained policies (session 13).

    python bench/raw/2026-12-17-cpu-session13/int8_open_loop.py RUN_DIR [RUN_DIR ...] [--windows 256]

For each run: its dataset's training and held-out windows, the EMA policy's full predicted action
window with the run's evaluation sampler, for float32 weights, bfloat16 compute, int8 U-Net
weights (float32 compute) and both, all with the same sampling key. Prints the open-loop MAE to
the demonstrations and the mean / max |actions - float32 actions| (normalized units)."""
import argparse
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import train as T
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.policy import Policy


def main():
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+")
    p.add_argument("--windows", type=int, default=256)
    p.add_argument("--json")
    a = p.parse_args()
    out = []
    for run in a.runs:
        lp = ckpt.load_policy(run)
        cfg = lp.config
        ds, _, dd = T.load_data(cfg, cfg.dataset_path,
                                normalizer=lp.normalizer)
        sets = {"train": dd, "heldout": T.heldout_dataset(cfg, ds)}
        base = cfg.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps)
        variants = {}
        for name, dt, w in (("float32", "float32", "dtype"), ("bfloat16", "bfloat16", "dtype"),
                            ("int8", "float32", "int8"), ("bfloat16+int8", "bfloat16", "int8")):
            pc = base.with_dtype(dt)
            pc = pc.replace(head_config=dataclasses.replace(pc.head_config, inference_weights=w))
            variants[name] = Policy(pc)
        row = {"run": run, "step": lp.step}
        for sname, d in sets.items():
            if d is None:
                continue
            ids = jnp.asarray(T.open_loop_window_ids(d, a.windows, 0))
            rng = jax.random.PRNGKey(0)
            raw = gather_windows(d, ids, lp.normalizer)
            batch = T.batch_from_windows(raw, cfg, rng, train=False)
            preds = {}
            for name, pol in variants.items():
                v = pol.inference_variables(lp.variables)
                preds[name] = np.asarray(jax.jit(pol.predict_full_chunk)(v, batch["obs"], rng))
            act = np.asarray(batch["action"])
            for name, pr in preds.items():
                d32 = np.abs(pr - preds["float32"])
                row[f"{sname}/{name}"] = {"mae_to_demo": float(np.abs(pr - act).mean()),
                                          "mean_diff_to_f32": float(d32.mean()), "max_diff_to_f32": float(d32.max())}
                print(f"{os.path.basename(run.rstrip('/'))} {sname:8s} {name:14s} MAE to demo "
                      f"{np.abs(pr - act).mean():.4f}  |a - a_f32| mean {d32.mean():.4f} max {d32.max():.4f}", flush=True)
        out.append(row)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
