"""Learning sweep: train several configs on one dataset and evaluate each closed loop.

    python bench/learn_sweep.py --out DIR --preset cpu --steps 2000 \
        --variant "eps:policy.head_config.prediction_type=epsilon" \
        --variant "sample:policy.head_config.prediction_type=sample" [--set k=v ...]

Every variant is `python -m rgbs_jax.train --preset P --set ...` with its own run directory under
DIR; the dataset is shared (collected by the first variant if missing). After training, each run is
evaluated on `--episodes` evaluation states of `--states`; one JSON line per variant goes to
DIR/sweep.jsonl as soon as it exists (training time, steps/s, final loss, the last open-loop
errors, success per condition and region), so a cut run keeps the variants it finished.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time


def last_open_loop(run_dir: str) -> dict:
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        return {}
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("val/open_loop_mae_train")]
    if not rows:
        return {}
    return {k: float(v) for k, v in rows[-1].items() if k.startswith("val/") and v}


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--out", required=True)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--steps", type=int)
    p.add_argument("--variant", action="append", default=[], help="NAME:k=v,k=v")
    p.add_argument("--set", dest="sets", action="append", default=[])
    p.add_argument("--episodes", type=int)
    p.add_argument("--states", default=None)
    p.add_argument("--eval-steps", type=int)
    p.add_argument("--worlds", type=int)
    p.add_argument("--no-eval", action="store_true", help="train only (open-loop metrics)")
    a = p.parse_args(argv)
    from rgbs_jax import train as T
    from rgbs_jax.config import load_config
    os.makedirs(a.out, exist_ok=True)
    log = os.path.join(a.out, "sweep.jsonl")
    for v in a.variant or ["base:"]:
        name, _, body = v.partition(":")
        sets = [*a.sets, f"name={name}", f"runs_dir={a.out}", *[s for s in body.split(",") if s]]
        if a.steps:
            sets.append(f"train.steps={a.steps}")
        cfg = load_config(a.preset, None, sets)
        t0 = time.perf_counter()
        out = T.train(cfg, run_eval=False, export=False, progress=False)
        t_train = time.perf_counter() - t0
        row = {"variant": name, "sets": sets, "train_s": round(t_train, 1), "steps": out["step"],
               "steps_per_s": out["steps_per_s"], "loss": out["loss"], **last_open_loop(cfg.run_dir)}
        print(json.dumps(row), flush=True)
        kw = {k: val for k, val in (("episodes", a.episodes), ("steps", a.eval_steps),
                                     ("worlds", a.worlds), ("states", a.states)) if val is not None}
        if not a.no_eval:
            from rgbs_jax import evaluate as E  # needs MuJoCo Warp
            t0 = time.perf_counter()
            try:
                summary = E.evaluate_run(cfg.run_dir, videos=1, progress=True, **kw)
                row.update(success=summary["success"], success_by_region=summary.get("success_by_region"),
                           eval_s=round(time.perf_counter() - t0, 1), compile_s=summary.get("compile_s"))
            except Exception as e:  # keep going: the next variant may still work
                row.update(eval_error=repr(e))
        with open(log, "a") as f:
            f.write(json.dumps(row) + "\n")
        print("RESULT " + json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
