"""bfloat16 mixed precision against float32 on a real dataset: `python -m rgbs_jax.bench.precision`.

    python -m rgbs_jax.bench.precision [--preset gpu] [--steps 2000] [--seeds 0 1]
                                       [--dtypes float32 bfloat16] [--eval] [--dataset PATH]
                                       [--runs-dir runs/precision] [--out DIR]

Trains the preset (`python -m rgbs_jax.train`'s job, collection of a missing dataset included) once
per dtype x seed for `--steps` steps and compares the loss curves from the runs' metrics.csv:

  precision gap  mean |log loss(bfloat16, seed s) - log loss(float32, seed s)| over the logged
                 steps: the same data order and noise, only the arithmetic differs;
  seed gap       mean |log loss(float32, seed 0) - log loss(float32, seed 1)|: run-to-run noise.

The verdict "within run-to-run noise" needs precision gap <= seed gap. Also per run: steps/s, the
last open-loop action error (train / held-out, against the mean action's) and, with `--eval`, the
closed-loop success of the final policy (normal / occluded; the policy computing in its dtype).
Writes `precision.png` (the curves) and `precision.json` under `--out`.
"""

from __future__ import annotations

import argparse
import json
import math
import os

from rgbs_jax.config import PRESETS, load_config


def _loss_by_step(rows: list[dict]) -> dict[int, float]:
    """Step -> training loss (the mean over the log interval where the run logged it)."""
    out = {}
    for r in rows:
        v = r.get("train/loss_mean", r.get("train/loss"))
        if v is not None and math.isfinite(v) and v > 0:
            out[int(r["step"])] = v
    return out


def _last(rows: list[dict], key: str):
    vals = [r[key] for r in rows if key in r]
    return vals[-1] if vals else None


def log_gap(a: dict[int, float], b: dict[int, float]) -> float:
    """Mean |log a - log b| over the steps both curves logged."""
    steps = sorted(set(a) & set(b))
    if not steps:
        raise ValueError("the two runs logged no common step")
    return sum(abs(math.log(a[s]) - math.log(b[s])) for s in steps) / len(steps)


def compare(curves: dict[tuple[str, int], dict[int, float]], seeds: list[int]) -> dict:
    """Precision gaps per seed and the float32 seed gap (needs float32 on two seeds)."""
    out = {"precision_gap": {}, "seed_gap": None}
    for s in seeds:
        if ("float32", s) in curves and ("bfloat16", s) in curves:
            out["precision_gap"][s] = log_gap(curves[("bfloat16", s)], curves[("float32", s)])
    if len(seeds) >= 2 and ("float32", seeds[0]) in curves and ("float32", seeds[1]) in curves:
        out["seed_gap"] = log_gap(curves[("float32", seeds[0])], curves[("float32", seeds[1])])
    if out["precision_gap"] and out["seed_gap"] is not None:
        out["within_noise"] = max(out["precision_gap"].values()) <= out["seed_gap"]
    return out


_COLOURS = [(40, 80, 200), (220, 120, 30), (40, 160, 60), (200, 60, 60), (120, 60, 160), (90, 90, 90)]
_STYLES = {"float32": "-", "bfloat16": "--"}  # one colour per seed, one line style per dtype


def plot(curves, path: str) -> str | None:
    """The loss curves of every run in one log-scale panel (`metrics.plot_panels`): a colour per
    seed, float32 solid and bfloat16 dashed (so that curves which coincide stay visible)."""
    from rgbs_jax.metrics import plot_panels

    keys = sorted(curves, key=lambda k: (k[1], k[0] != "float32", k[0]))
    steps = sorted(set().union(*(curves[k] for k in keys))) if keys else []
    rows = [{"step": s, **{f"{d}_s{e}": curves[(d, e)][s] for d, e in keys if s in curves[(d, e)]}} for s in steps]
    seeds = sorted({e for _, e in keys})
    series = [
        (f"{d}_s{e}", f"{d}, seed {e}", _COLOURS[seeds.index(e) % len(_COLOURS)], _STYLES.get(d, ":")) for d, e in keys
    ]
    return plot_panels(rows, [("training loss, float32 and bfloat16 mixed precision", series, True)], path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.bench.precision", description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", choices=PRESETS, default="gpu")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--dtypes", nargs="+", choices=("float32", "bfloat16"), default=["float32", "bfloat16"])
    p.add_argument("--eval", action="store_true", help="closed-loop success of each final policy")
    p.add_argument("--dataset", help="use this dataset (default: the preset's, collected if missing)")
    p.add_argument("--runs-dir", default=os.path.join("runs", "precision"))
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="more config overrides for every run"
    )
    p.add_argument("--out", default=None, help="where precision.png / .json go (default: --runs-dir)")
    a = p.parse_args(argv)
    if a.steps < 1:
        p.error(f"--steps must be >= 1, got {a.steps}")
    from rgbs_jax import train as T
    from rgbs_jax.metrics import read_metrics

    out_dir = a.out or a.runs_dir
    os.makedirs(out_dir, exist_ok=True)
    curves, runs = {}, []
    for seed in a.seeds:
        for dtype in a.dtypes:
            name = f"{a.preset}_{dtype}_s{seed}"
            sets = [
                f"policy.dtype={dtype}",
                f"train.seed={seed}",
                f"train.steps={a.steps}",
                f"runs_dir={a.runs_dir}",
                f"name={name}",
                "train.eval_every=0",
                *a.set,
            ]
            if a.dataset:
                sets.append(f"data.dataset={a.dataset}")
            cfg = load_config(a.preset, sets=sets)
            if cfg.data.dataset is None:
                # the dataset `python -m rgbs_jax.train --preset P` uses (same data settings, the
                # default runs directory), shared by every run here and collected once if missing
                shared = load_config(a.preset, sets=list(a.set)).dataset_path
                cfg = load_config(a.preset, sets=sets + [f"data.dataset={shared}"])
            print(f"=== {name}: {a.steps} steps", flush=True)
            res = T.train(cfg, progress=False, run_eval=a.eval, export=False)
            rows = read_metrics(res["run_dir"])
            curves[(dtype, seed)] = _loss_by_step(rows)
            row = {
                "dtype": dtype,
                "seed": seed,
                "run_dir": res["run_dir"],
                "steps_per_s": res.get("steps_per_s"),
                "final_loss": res.get("loss"),
                "open_loop_train": _last(rows, "val/open_loop_mae_train"),
                "open_loop_heldout": _last(rows, "val/open_loop_mae_heldout"),
                "mean_action_heldout": _last(rows, "val/mean_action_mae_heldout"),
            }
            if a.eval and res.get("eval"):
                row["success"] = dict(res["eval"]["success"])
            runs.append(row)
            print(
                f"[{name}] {row['steps_per_s'] or float('nan'):.1f} steps/s, final loss "
                f"{row['final_loss']:.4g}, open-loop held-out {row['open_loop_heldout']}"
                + (f", success {row['success']}" if "success" in row else ""),
                flush=True,
            )
    cmp = compare(curves, a.seeds)
    print("\n| dtype | seed | steps/s | final loss | open-loop train / held-out | success normal / occluded |")
    print("|---|---:|---:|---:|---:|---:|")
    for r in runs:
        ol = (
            f"{r['open_loop_train']:.4f} / {r['open_loop_heldout']:.4f}"
            if r["open_loop_train"] is not None and r["open_loop_heldout"] is not None
            else "-"
        )
        sc = " / ".join(f"{100 * v:.1f} %" for v in r["success"].values()) if "success" in r else "-"
        print(f"| {r['dtype']} | {r['seed']} | {r['steps_per_s'] or 0:.1f} | {r['final_loss']:.4g} | {ol} | {sc} |")
    gaps = ", ".join(f"seed {s}: {g:.4f}" for s, g in cmp["precision_gap"].items())
    print(
        f"\nmean |log loss| gap, bfloat16 vs float32 on the same seed: {gaps or '-'}; "
        f"float32 seed {a.seeds[0]} vs seed {a.seeds[1] if len(a.seeds) > 1 else '-'}: "
        f"{cmp['seed_gap'] if cmp['seed_gap'] is None else round(cmp['seed_gap'], 4)}"
        + (f" -> {'within' if cmp['within_noise'] else 'NOT within'} run-to-run noise" if "within_noise" in cmp else "")
    )
    plot(curves, os.path.join(out_dir, "precision.png"))
    with open(os.path.join(out_dir, "precision.json"), "w") as f:
        json.dump(
            {
                "preset": a.preset,
                "steps": a.steps,
                "runs": runs,
                "compare": {**cmp, "precision_gap": {str(k): v for k, v in cmp["precision_gap"].items()}},
                "curves": {f"{d}_s{s}": c for (d, s), c in curves.items()},
            },
            f,
            indent=2,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
