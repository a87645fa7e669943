"""Paired comparison of two trace.py npz files on the same states: success by step H in each,
Wilson 95 % intervals, and McNemar's exact test (`rgbs_jax.stats.mcnemar_test`). Diagnostic only.

    python paired.py A.npz B.npz [H]
"""

import sys

import numpy as np

from rgbs_jax.stats import mcnemar_test, wilson_interval

a, b = np.load(sys.argv[1]), np.load(sys.argv[2])
h = int(sys.argv[3]) if len(sys.argv) > 3 else 300
assert (a["idx"] == b["idx"]).all(), "the traces hold different states"
sa, sb = a["succ"][h - 1].astype(bool), b["succ"][h - 1].astype(bool)
for name, s in ((sys.argv[1], sa), (sys.argv[2], sb)):
    lo, hi = wilson_interval(int(s.sum()), len(s))
    print(f"{name}: {int(s.sum())} / {len(s)} by step {h} [{100 * lo:.1f}, {100 * hi:.1f}] %")
print("McNemar (A vs B):", mcnemar_test(list(sa), list(sb)))
