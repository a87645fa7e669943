"""Success against the reach's aim error (palm by FK of the commanded targets at step T, minus the
cube's initial position, less the expert's PALM_X), from trace.py npz files. Diagnostic only.

    python success_by_aim.py [--t 45] NPZ ...
"""

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from rgbs_jax.experts.pick_place import PALM_X
from rgbs_jax.kinematics import KinematicChain, site_pose
from rgbs_jax.sim import make_env

p = argparse.ArgumentParser()
p.add_argument("--t", type=int, default=45)
p.add_argument("--horizon", type=int, default=300)
p.add_argument("paths", nargs="+")
args = p.parse_args()
env = make_env("pick_place", num_worlds=1, image_size=16, physics="mujoco")
chain = KinematicChain.from_mujoco(env.mj_model)
palm_of = jax.jit(jax.vmap(lambda q: site_pose(chain, q, rc.PALM_SITE)[0]))
for path in args.paths:
    d = np.load(path)
    palm = np.asarray(palm_of(jnp.asarray(d["action"][args.t, :, : rc.NUM_JOINTS])))
    err = palm[:, :2] - d["cube"][0, :, :2] - np.array([PALM_X, 0.0])
    ok = d["succ"][min(args.horizon, d["succ"].shape[0]) - 1]
    print(f"{path} (t={args.t}, success by step {args.horizon}: {int(ok.sum())} / {len(ok)})")
    for name, e in (("|x error|", np.abs(err[:, 0])), ("|y error|", np.abs(err[:, 1])), ("xy error", np.hypot(*err.T))):
        for lo, hi in ((0, 0.01), (0.01, 0.02), (0.02, 0.04), (0.04, 1.0)):
            m = (e >= lo) & (e < hi)
            print(f"   {name} in [{lo * 100:.0f}, {hi * 100:.0f}) cm: {int(ok[m].sum())} / {int(m.sum())}")
