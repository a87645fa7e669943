"""How much a trained policy's actions depend on its saliency input (session 14).

    python bench/raw/2026-12-17-cpu-session14/saliency_sensitivity.py RUN_DIR [RUN_DIR ...] [--windows 256]

For each run: its dataset's training windows, split into those with any contact in the observed
frames and those without; the EMA policy's full predicted action window (the run's evaluation
sampler, one sampling key for every variant) with the saliency maps as recorded, all zero, and
rolled by 7, 14 and 29 px (Table 4's 25, 50, 100 px of 224 px at 64 px); plus the RGB images
rolled by 7 px as a yardstick of what a visual change of that size does. Prints the mean
|a - a_recorded| (normalized units) and the open-loop MAE to the demonstrations."""
import argparse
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
        ds, _, dd = T.load_data(cfg, cfg.dataset_path, normalizer=lp.normalizer)
        pol = Policy(cfg.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps))
        v = pol.inference_variables(lp.variables)
        predict = jax.jit(pol.predict_full_chunk)
        ids = jnp.asarray(T.open_loop_window_ids(dd, a.windows, 0))
        rng = jax.random.PRNGKey(0)
        raw = gather_windows(dd, ids, lp.normalizer)
        batch = T.batch_from_windows(raw, cfg, rng, train=False)
        obs = batch["obs"]
        sal = obs["saliency"]  # (B, T_o, C, h, w)
        touched = np.asarray(sal.reshape(sal.shape[0], -1).max(axis=1) > 0.05)
        variants = {"recorded": obs,
                    "saliency zero": {**obs, "saliency": jnp.zeros_like(sal)}}
        for px in (7, 14, 29):
            variants[f"saliency rolled {px} px"] = {**obs, "saliency": jnp.roll(sal, (px, px), axis=(-2, -1))}
        variants["rgb rolled 7 px"] = {**obs, "rgb": jnp.roll(obs["rgb"], (7, 7), axis=(-3, -2))}
        preds = {k: np.asarray(predict(v, o, rng)) for k, o in variants.items()}
        act = np.asarray(batch["action"])
        row = {"run": run, "fusion": cfg.policy.fusion, "saliency_mode": cfg.saliency.mode,
               "windows": int(len(touched)), "windows_with_contact": int(touched.sum())}
        name = os.path.basename(run.rstrip("/"))
        print(f"{name}: {len(touched)} windows, {int(touched.sum())} with contact "
              f"(max saliency > 0.05 in an observed frame)", flush=True)
        for k, pr in preds.items():
            d = np.abs(pr - preds["recorded"]).mean(axis=(1, 2))
            r = {"mae_to_demo": float(np.abs(pr - act).mean()),
                 "diff_all": float(d.mean()),
                 "diff_contact": float(d[touched].mean()) if touched.any() else None,
                 "diff_no_contact": float(d[~touched].mean()) if (~touched).any() else None}
            row[k] = r
            print(f"  {k:24s} MAE to demo {r['mae_to_demo']:.4f}  |a - a_rec| all {r['diff_all']:.4f}"
                  f"  contact {r['diff_contact'] if r['diff_contact'] is None else round(r['diff_contact'], 4)}"
                  f"  no contact {r['diff_no_contact'] if r['diff_no_contact'] is None else round(r['diff_no_contact'], 4)}",
                  flush=True)
        out.append(row)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
