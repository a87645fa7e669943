"""compare.py NAME=RESULTS.json ...: success per condition with Wilson 95 % intervals, and paired
McNemar tests (by state index) of the pairs given with --pair A,B (names), per condition.

    python compare.py rgbs_random=/tmp/s23/encoder/eval/rgbs_random_2000/results.json ... \
        --pair rgbs_pretrained,rgbs_random --pair vision_pretrained,vision_random
"""

import argparse
import json

from rgbs_jax import stats

CONDITIONS = ("normal", "occluded", "occluded_no_touch")


def by_condition(path):
    r = json.load(open(path))
    out = {}
    for e in r["episodes"]:
        out.setdefault(e["condition"], []).append(e)
    return r, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("results", nargs="+", help="NAME=path/to/results.json")
    ap.add_argument("--pair", action="append", default=[], help="A,B: paired tests of A against B")
    args = ap.parse_args()
    runs = {}
    for spec in args.results:
        name, path = spec.split("=", 1)
        runs[name] = by_condition(path)
    print("| policy | step | " + " | ".join(CONDITIONS) + " |")
    print("|---|---:|" + "---|" * len(CONDITIONS))
    for name, (r, eps) in runs.items():
        cells = []
        for c in CONDITIONS:
            ok = [bool(e["success"]) for e in eps.get(c, [])]
            if not ok:
                cells.append("-")
                continue
            lo, hi = stats.wilson_interval(sum(ok), len(ok))
            cells.append(f"{sum(ok)} / {len(ok)} = {100 * sum(ok) / len(ok):.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]")
        print(f"| {name} | {r['step']} | " + " | ".join(cells) + " |")
    print()
    print("| A against B | condition | both | A only | B only | neither | diff | McNemar p |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for pair in args.pair:
        a, b = pair.split(",")
        for c in CONDITIONS:
            ea, eb = runs[a][1].get(c), runs[b][1].get(c)
            if not ea or not eb:
                continue
            x, y = stats.paired_episodes(ea, eb)
            t = stats.mcnemar_test(x, y)
            print(
                f"| {a} vs {b} | {c} | {t['both']} | {t['a_only']} | {t['b_only']} | {t['neither']} "
                f"| {100 * t['diff']:+.1f} pts | {t['p_value']:.3f} |"
            )
    # within one policy: normal against the occluded conditions
    print()
    print("| policy | A against B | both | A only | B only | McNemar p |")
    print("|---|---|---:|---:|---:|---:|")
    for name, (_, eps) in runs.items():
        for ca, cb in (("normal", "occluded"), ("occluded", "occluded_no_touch")):
            if ca in eps and cb in eps:
                x, y = stats.paired_episodes(eps[ca], eps[cb])
                t = stats.mcnemar_test(x, y)
                print(f"| {name} | {ca} vs {cb} | {t['both']} | {t['a_only']} | {t['b_only']} | {t['p_value']:.3f} |")


if __name__ == "__main__":
    main()
