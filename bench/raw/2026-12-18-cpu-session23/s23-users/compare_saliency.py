"""Node-vs-dense saliency: two runs (data.saliency_source = contacts and nodes, otherwise the same
config, data and seed) compared on (1) closed-loop success per condition, paired by evaluation
state: 95 % Wilson intervals, McNemar's exact test (rgbs_jax.stats); (2) the open-loop action error
on the held-out episode's windows (metrics.csv, val/*_heldout) at every logged step.

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session23/s23-users/compare_saliency.py \
        RUNS/sal_contacts RUNS/sal_nodes [EVAL_SUBDIR]

(extends bench/raw/2026-12-18-cpu-session22/s22-users/compare_saliency.py)
"""

import csv
import json
import sys
from pathlib import Path

from rgbs_jax import stats

a_run, b_run = Path(sys.argv[1]), Path(sys.argv[2])
sub = sys.argv[3] if len(sys.argv) > 3 else "eval"
a, b = (json.loads((r / sub / "results.json").read_text()) for r in (a_run, b_run))
print(f"a = {a['run']} (step {a['step']}); b = {b['run']} (step {b['step']}); states {a['states']}")
print()
print("| condition | a: contacts | b: nodes | both | a only | b only | neither | McNemar p |")
print("|---|---|---|---|---|---|---|---|")
for c in [c for c in ("normal", "occluded", "occluded_no_touch") if any(e["condition"] == c for e in a["episodes"])]:
    ea = [e for e in a["episodes"] if e["condition"] == c]
    eb = [e for e in b["episodes"] if e["condition"] == c]
    sa, sb = stats.paired_episodes(ea, eb)
    t = stats.mcnemar_test(sa, sb)

    def cell(s):
        lo, hi = stats.wilson_interval(sum(s), len(s))
        return f"{sum(s)}/{len(s)} = {100 * sum(s) / len(s):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"

    print(
        f"| {c} | {cell(sa)} | {cell(sb)} | {t['both']} | {t['a_only']} | {t['b_only']} | {t['neither']} "
        f"| {t['p_value']:.3f} |"
    )
print()
cols = ("val/open_loop_mae_heldout", "val/mean_action_mae_heldout", "val/open_loop_mae_train")
rows = {}
for name, r in (("contacts", a_run), ("nodes", b_run)):
    with open(r / "metrics.csv") as f:
        for row in csv.DictReader(f):
            if row.get(cols[0]):
                rows.setdefault(int(row["step"]), {})[name] = row
print(
    "| step | held-out open-loop MAE [rad]: contacts | nodes | mean-action baseline | train-window MAE: contacts | nodes |"
)
print("|---|---|---|---|---|---|")
for step in sorted(rows):
    r = rows[step]
    if len(r) < 2:
        continue
    c, n = r["contacts"], r["nodes"]
    print(
        f"| {step} | {float(c[cols[0]]):.4f} | {float(n[cols[0]]):.4f} | {float(c[cols[1]]):.4f} "
        f"| {float(c[cols[2]]):.4f} | {float(n[cols[2]]):.4f} |"
    )
