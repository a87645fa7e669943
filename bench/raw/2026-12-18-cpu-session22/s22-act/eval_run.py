"""Closed loop of one checkpoint, normal condition, N demo-range states, MuJoCo C physics (whatever
the run's config says: runs made before `physics` existed resolve to MuJoCo Warp, slow on a CPU),
with the action queue and, for ACT with M given, temporal ensembling (ACTConfig.temporal_ensemble_coeff
set at evaluation only). Results in OUT/<variant>/ (evaluate.write_outputs).

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session22/s22-act/eval_run.py RUN STEP N OUT [M ...] [--no-queue]
        [--steps=S] [--exec=E,E2,...]

--steps: control steps per episode (default: the run's eval.steps); --exec: the action queue's
n_action_steps at evaluation (default: the run's; each value one more queue variant "queue_e<E>").
"""
import dataclasses
import json
import os
import sys
import time

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import evaluate as E

args = [a for a in sys.argv[1:] if not a.startswith("--")]
opts = dict(a[2:].split("=", 1) for a in sys.argv[1:] if a.startswith("--") and "=" in a)
run, step, n, out = args[0], int(args[1]), int(args[2]), args[3]
ms = [float(m) for m in args[4:]]
lp = ckpt.load_policy(run, step=step)
lp = dataclasses.replace(lp, config=dataclasses.replace(lp.config, physics="mujoco"))
kw = dict(episodes=n, conditions=("normal",), videos=1, progress=False, states="demo_range")
if "steps" in opts:
    kw["steps"] = int(opts["steps"])
variants = [] if "--no-queue" in sys.argv else [("queue", lp)]
for e in (opts["exec"].split(",") if "exec" in opts else []):
    pc = lp.policy_config.replace(n_action_steps=int(e))
    variants.append((f"queue_e{e}", dataclasses.replace(lp, policy_config=pc)))
for m in ms:
    pc = lp.policy_config
    pc = pc.replace(head_config=dataclasses.replace(pc.head_config, temporal_ensemble_coeff=m))
    variants.append((f"ensemble_{m:g}", dataclasses.replace(lp, policy_config=pc)))
for name, policy in variants:
    t0 = time.time()
    res = E.evaluate_policy(policy, **kw)
    E.write_outputs(os.path.join(out, name), policy, res,
                    extra={"step": lp.step, "n_action_steps": policy.policy_config.n_action_steps,
                           "temporal_ensemble_coeff": policy.policy_config.head_config.to_dict().get("temporal_ensemble_coeff")})
    print(json.dumps({"run": run, "variant": name, "step": lp.step, "steps": kw.get("steps"), "success": res.success,
                      "by_region": res.success_by_region, "run_s": res.run_s, "compile_s": res.compile_s,
                      "wall_s": round(time.time() - t0)}), flush=True)
