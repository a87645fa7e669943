"""Success by step per condition from trace.py's npz, Wilson 95 % intervals; 24-state subset too."""
import sys, numpy as np
from rgbs_jax.stats import wilson_interval
from envs.tasks import get_task
from envs.tasks.base import select_eval_states, take_eval_states
d = np.load(sys.argv[1]); succ = d["succ"]; cond = d["cond"]; idx = d["idx"]
sub24 = set(int(i) for i in take_eval_states(select_eval_states(get_task("pick_place"), "demo_range"), 24, spread=True))
for horizon in (300, 400):
    if horizon > succ.shape[0]:
        continue
    for c in dict.fromkeys(cond):
        m = cond == c
        s = succ[horizon - 1, m]
        k, n = int(s.sum()), int(m.sum())
        lo, hi = wilson_interval(k, n)
        m24 = m & np.isin(idx, list(sub24))
        k24 = int(succ[horizon - 1, m24].sum())
        print(f"steps {horizon} {c:18s} {k:2d}/{n} = {100*k/n:5.1f} % [{100*lo:.1f}, {100*hi:.1f}]   24-state subset {k24}/{int(m24.sum())}")
