"""Closed loop of one checkpoint of an ACT run, normal condition, N demo-range states, first with
the action queue (n_action_steps per chunk, as trained), then with temporal ensembling
(ACTConfig.temporal_ensemble_coeff = M at evaluation only: a window every step, averaged), one
process and env. Results in OUT/queue and OUT/ensemble_<M>/ (evaluate.write_outputs).

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session21/s21-act/eval_act.py RUN STEP N M OUT
"""
import dataclasses
import json
import os
import sys
import time

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import evaluate as E

run, step, n, m, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), sys.argv[5]
lp = ckpt.load_policy(run, step=step)
kw = dict(episodes=n, conditions=("normal",), videos=0, progress=False, states="demo_range")
variants = [("queue", lp)]
pc = lp.policy_config
pc = pc.replace(head_config=dataclasses.replace(pc.head_config, temporal_ensemble_coeff=m))
variants.append((f"ensemble_{m:g}", dataclasses.replace(lp, policy_config=pc)))
for name, policy in variants:
    t0 = time.time()
    res = E.evaluate_policy(policy, **kw)
    E.write_outputs(os.path.join(out, name), policy, res,
                    extra={"step": lp.step, "temporal_ensemble_coeff": None if name == "queue" else m})
    print(json.dumps({"variant": name, "step": lp.step, "success": res.success, "by_region": res.success_by_region,
                      "run_s": res.run_s, "compile_s": res.compile_s, "wall_s": round(time.time() - t0)}), flush=True)
