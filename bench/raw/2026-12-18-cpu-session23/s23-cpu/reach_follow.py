"""Does the reach follow the cube? The palm (FK of the commanded targets) at step T (default 45,
before any touch in most episodes) regressed on the cube's initial x and y, for trace.py npz
files and for demonstrations. Slope 1 and a small residual: the policy aims at the cube; slope 0:
it goes to the same place whatever the cube. Diagnostic only.

    python reach_follow.py [--t 45] NPZ|STORE ...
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
p.add_argument("paths", nargs="+")
args = p.parse_args()
env = make_env("pick_place", num_worlds=1, image_size=16, physics="mujoco")
chain = KinematicChain.from_mujoco(env.mj_model)
palm_of = jax.jit(jax.vmap(lambda q: site_pose(chain, q, rc.PALM_SITE)[0]))


def fit(tag, cube_xy, palm_xy, extra=""):
    for k, ax in enumerate("xy"):
        c, q = cube_xy[:, k], palm_xy[:, k] - (PALM_X if k == 0 else 0.0)
        slope, icpt = np.polyfit(c, q, 1)
        res = q - (slope * c + icpt)
        err = q - c
        print(
            f"{tag} {ax}: slope {slope:+.2f}  residual sd {np.std(res) * 100:.2f} cm  aim error (palm - cube) mean "
            f"{np.mean(err) * 100:+.2f} sd {np.std(err) * 100:.2f} cm  (cube {ax} spread sd {np.std(c) * 100:.2f} cm){extra}"
        )


for path in args.paths:
    if path.endswith(".npz"):
        d = np.load(path)
        cube = d["cube"][0, :, :2]
        palm = np.asarray(palm_of(jnp.asarray(d["action"][args.t, :, : rc.NUM_JOINTS])))
        fit(f"{path} t={args.t} n={len(cube)}", cube, palm[:, :2])
    else:
        import zarr

        r = zarr.open(path, mode="r")
        ends = r["meta/episode_ends"][:]
        starts = np.concatenate([[0], ends[:-1]])
        act = r["data/action"][:]
        cor = r["data/correction"][:]
        cube = r["meta/episodes/init_state"][:, :2]
        palm = np.asarray(palm_of(jnp.asarray(act[starts + args.t, : rc.NUM_JOINTS])))
        corrected = np.asarray([cor[a:b].any() for a, b in zip(starts, ends)])
        fit(f"{path} t={args.t} n={len(cube)} all", cube, palm[:, :2])
        fit("   uncorrected", cube[~corrected], palm[~corrected, :2])
