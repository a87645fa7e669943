"""Closed loop of a trained ACT run with temporal ensembling switched on at evaluation only
(ACTConfig.temporal_ensemble_coeff = M; training does not depend on it), results in
<run>/eval_ensemble_<M>/.

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session20/f-act/eval_ensembled.py RUN_DIR M
"""
import dataclasses
import json
import os
import sys

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import evaluate as E

run, m = sys.argv[1], float(sys.argv[2])
lp = ckpt.load_policy(run)
pc = lp.policy_config
pc = pc.replace(head_config=dataclasses.replace(pc.head_config, temporal_ensemble_coeff=m))
lp = dataclasses.replace(lp, policy_config=pc)
res = E.evaluate_policy(lp, progress=False)
out = os.path.join(run, f"eval_ensemble_{m:g}")
E.write_outputs(out, lp, res, extra={"temporal_ensemble_coeff": m})
print(json.dumps({"success": res.success, "by_region": res.success_by_region,
                  "run_s": res.run_s, "compile_s": res.compile_s}))
