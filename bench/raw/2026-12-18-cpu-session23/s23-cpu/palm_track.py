"""Palm (FK of the commanded targets) minus cube, every 10 steps, for some worlds of a trace.py npz
and the same for demonstrations. Diagnostic only: python palm_track.py NPZ [w ...] | demos STORE [i ...]"""

import sys

import jax
import jax.numpy as jnp
import numpy as np
from grasp_geometry import closure  # noqa (same module folder)

from envs.robot import constants as rc
from rgbs_jax.experts.pick_place import PALM_X
from rgbs_jax.kinematics import KinematicChain, site_pose
from rgbs_jax.sim import make_env

env = make_env("pick_place", num_worlds=1, image_size=16, physics="mujoco")
chain = KinematicChain.from_mujoco(env.mj_model)
palm_of = jax.jit(jax.vmap(lambda q: site_pose(chain, q, rc.PALM_SITE)[0]))


def show(tag, act, cube, tact, extra=""):
    p = np.asarray(palm_of(jnp.asarray(act[:, : rc.NUM_JOINTS])))
    ft = int(np.argmax(tact > 0.05)) if (tact > 0.05).any() else -1
    print(f"{tag} first touch {ft} {extra}")
    for t in range(0, len(act), 10):
        print(
            f"   t{t:3d} dx {p[t, 0] - cube[t, 0] - PALM_X:+.3f} dy {p[t, 1] - cube[t, 1]:+.3f} z {p[t, 2]:.3f} cube z {cube[t, 2]:.3f} clos {closure(act[t]):+.2f} tact {tact[t]:.2f}"
        )


if sys.argv[1] == "demos":
    import zarr

    r = zarr.open(sys.argv[2], mode="r")
    ends = r["meta/episode_ends"][:]
    for i in map(int, sys.argv[3:]):
        a, b = (0 if i == 0 else ends[i - 1]), ends[i]
        act = r["data/action"][a:b]
        tac = r["data/tactile"][a:b].sum(-1)
        c0 = r["meta/episodes/init_state"][i][:2]
        cube = np.tile(np.array([c0[0], c0[1], 0.0]), (b - a, 1))
        show(f"demo {i} corrected {bool(r['data/correction'][a:b].any())}", act, cube, tac)
else:
    d = np.load(sys.argv[1])
    for w in map(int, sys.argv[2:]):
        show(
            f"world {w} idx {d['idx'][w]} succ {bool(d['succ'][-1, w])}",
            d["action"][:, w],
            d["cube"][:, w],
            d["tact"][:, w],
        )
