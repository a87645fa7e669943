"""Draws every figure from stored data into /tmp/s21/s21-users/pics (to look at)."""
import glob, json, os, sys
from collections import defaultdict
import numpy as np
from rgbs_jax import tables, metrics, evaluate
from rgbs_jax.bench import precision
out = sys.argv[1] if len(sys.argv) > 1 else "/tmp/s21/s21-users/pics"
os.makedirs(out, exist_ok=True)
# tables
for root, tab in (("results", "table1"), ("results/cpu", "table1"), ("results/cpu", "table3"), ("results/cpu", "table4")):
    by = defaultdict(list)
    for p in sorted(glob.glob(f"{root}/{tab}/*.json")):
        d = json.load(open(p))
        c = d["cell"]; c["paper"] = tuple(c["paper"]) if c.get("paper") else None
        by[json.dumps(d["cell"], sort_keys=True)].append((d["seed"], d["run_dir"], d["results"]))
    res = [tables.CellResult(tables.Cell(**json.loads(k)), v, 64) for k, v in by.items()]
    conds = sorted({e["condition"] for r in res for _, _, x in r.runs for e in x["episodes"]},
                   key=tables.CONDITIONS.index)
    p = tables.grouped_bars_png(f"{out}/{root.replace('/', '_')}_{tab}.png", res, f"{tables.TITLES[tab]}, from {root}", conds)
    print(p)
# curves
for i, csvp in enumerate(["bench/raw/2026-12-15-h200-learn", "bench/raw/2026-12-16-h100-protocol/call5/proto_dp_rgbs"]):
    print(metrics.plot_curves(csvp, f"{out}/curves_{i}.png"))
# evaluation bars
for i, rp in enumerate(["bench/raw/2026-12-16-h100-protocol/call5/proto_dp_rgbs/eval/results.json", "bench/raw/2026-12-16-cpu-default-job/results.json"]):
    r = json.load(open(rp))
    print(evaluate.bar_chart_png(f"{out}/success_{i}.png", r["success"], f"{r['run']} (step {r['step']})", r["episodes"]))
# precision
pj = json.load(open("bench/raw/2026-12-16-cpu-session7/precision.json"))
print(list(pj)[:10])
