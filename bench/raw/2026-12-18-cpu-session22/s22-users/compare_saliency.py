"""Node-vs-dense saliency: two runs' eval/results.json paired by state, per condition: success
with 95 % Wilson intervals and McNemar's exact test (rgbs_jax.stats).

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session22/s22-users/compare_saliency.py \
        CONTACTS_RESULTS.json NODES_RESULTS.json
"""
import json
import sys

from rgbs_jax import stats

a_path, b_path = sys.argv[1:3]
a, b = (json.load(open(p)) for p in (a_path, b_path))
print(f"a = {a['run']} ({a_path}, step {a['step']}); b = {b['run']} ({b_path}, step {b['step']})")
print("| condition | a: contacts | b: nodes | both | a only | b only | neither | McNemar p |")
print("|---|---|---|---|---|---|---|---|")
for c in sorted({e["condition"] for e in a["episodes"]} & {e["condition"] for e in b["episodes"]}):
    ea = [e for e in a["episodes"] if e["condition"] == c]
    eb = [e for e in b["episodes"] if e["condition"] == c]
    sa, sb = stats.paired_episodes(ea, eb)
    t = stats.mcnemar_test(sa, sb)
    def cell(s):
        lo, hi = stats.wilson_interval(sum(s), len(s))
        return f"{sum(s)}/{len(s)} = {100 * sum(s) / len(s):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
    print(f"| {c} | {cell(sa)} | {cell(sb)} | {t['both']} | {t['a_only']} | {t['b_only']} | {t['neither']} "
          f"| {t['p_value']:.3f} |")
