"""Reads probe_trace.py's trace.pkl: (1) where the recorded saliency frames differ; (2) per physics
call of the 4-device run, the 1-device world with the same time and nearest qpos: do inputs
(state, ctrl = the policy's action) differ, and do equal inputs give bit-equal outputs? (3) each
1-device world replayed alone in a fresh CPhysics: bit-equal to its batched step?"""
import pickle
import sys

import numpy as np

tr = pickle.load(open(sys.argv[1], "rb"))
a, b = tr["outs"][1], tr["outs"][4]
s1, s4 = a["saliency"].astype(int), b["saliency"].astype(int)
dif = np.abs(s1 - s4)
print("saliency frames (F, R, C, H, W)", s1.shape, "max", dif.max(), "pixels differing", int((dif > 0).sum()),
      "of", dif.size, "per frame", [int((dif[f] > 0).sum()) for f in range(dif.shape[0])],
      "max value in frames", s1.max())
print("first_chunk |1-4| max", float(np.max(np.abs(a["first_chunk"] - b["first_chunk"]))))
print("final_qpos |1-4| max", float(np.max(np.abs(a["final_qpos"] - b["final_qpos"]))))
calls = {n: [c for c in tr["log"] if c[0] == n and c[1] > 0] for n in (1, 4)}
print("step calls:", {n: len(v) for n, v in calls.items()})


def worlds(c):
    _, _, ins, outs, _, arrays, res = c
    n = arrays[0].shape[0]
    return [({k: v[w] for k, v in zip(ins, arrays)}, [r[w] for r in res]) for w in range(n)]


one = [(i, w, x, y) for i, c in enumerate(calls[1]) for w, (x, y) in enumerate(worlds(c))]
for c in calls[4]:
    for x4, y4 in worlds(c):
        cand = [(float(np.max(np.abs(x1["qpos"] - x4["qpos"]))), i, w, x1, y1) for i, w, x1, y1 in one
                if x1["time"] == x4["time"]]
        dq, i, w, x1, y1 = min(cand, key=lambda z: z[0])
        din = {k: float(np.max(np.abs(x1[k].astype(np.float64) - x4[k]))) for k in x1 if x1[k].size}
        dout = max(float(np.max(np.abs(p.astype(np.float64) - q))) for p, q in zip(y1, y4) if p.size)
        print(f"t={float(x4['time']):.3f} world {w}: |in diff| state "
              f"{max(v for k, v in din.items() if k != 'ctrl'):.3g} ctrl {din['ctrl']:.3g} -> out {dout:.3g}")
