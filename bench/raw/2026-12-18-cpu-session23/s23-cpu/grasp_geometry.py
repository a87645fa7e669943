"""Where the hand is at the first touch, and how far it closes after it: the demonstrations
(a zarr store) against closed-loop traces (trace.py npz). Diagnostic only.

The palm position is FK of the commanded joint targets (the action) at the first frame whose
tactile sum exceeds 0.05, minus the cube's position then (demos: its initial position, the cube
has not moved yet; traces: its recorded position). Closure: the hand command projected on the
expert's OPEN -> CLOSED line (0 open, 0.5 the `feel` pose, 1 closed).

    python grasp_geometry.py demos STORE [N]
    python grasp_geometry.py trace NPZ [NPZ ...]
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from rgbs_jax.experts.pick_place import CLOSED, OPEN, PALM_X
from rgbs_jax.kinematics import KinematicChain, site_pose
from rgbs_jax.sim import make_env

env = make_env("pick_place", num_worlds=1, image_size=16, physics="mujoco")
chain = KinematicChain.from_mujoco(env.mj_model)
palm_of = jax.jit(jax.vmap(lambda q: site_pose(chain, q, rc.PALM_SITE)[0]))
open_, closed = np.asarray(OPEN), np.asarray(CLOSED)
hand_idx = np.arange(rc.NUM_JOINTS - open_.shape[0], rc.NUM_JOINTS)


def closure(a):
    d = closed - open_
    return ((a[..., hand_idx] - open_) @ d) / (d @ d)


def describe(name, off, clos, ok):
    off = np.asarray(off)
    print(
        f"{name}: n={len(off)}  palm-cube at first touch, x (minus PALM_X {PALM_X}): mean {np.mean(off[:, 0]):+.4f} "
        f"sd {np.std(off[:, 0]):.4f};  y: mean {np.mean(off[:, 1]):+.4f} sd {np.std(off[:, 1]):.4f}; "
        f"|y| > 1 cm: {np.mean(np.abs(off[:, 1]) > 0.01):.2f}"
    )
    for lag in (10, 20, 30, 40):
        c = np.asarray([x[lag] if len(x) > lag else np.nan for x in clos])
        print(
            f"   closure {lag:2d} steps after the first touch: mean {np.nanmean(c):.2f}, share > 0.75: "
            f"{np.nanmean(c > 0.75):.2f}"
            + (
                f"  (succ {np.nanmean(c[ok]):.2f} / fail {np.nanmean(c[~ok]):.2f})"
                if ok is not None and ok.any() and (~ok).any()
                else ""
            )
        )


def main():
    if sys.argv[1] == "demos":
        import zarr

        r = zarr.open(sys.argv[2], mode="r")
        ends = r["meta/episode_ends"][:]
        n = int(sys.argv[3]) if len(sys.argv) > 3 else len(ends)
        act, tac, cor = (
            r["data/action"][: ends[n - 1]],
            r["data/tactile"][: ends[n - 1]],
            r["data/correction"][: ends[n - 1]],
        )
        init = r["meta/episodes/init_state"][:n]
        offs, clos, corrected = [], [], []
        for i in range(n):
            a, b = (0 if i == 0 else ends[i - 1]), ends[i]
            t = tac[a:b].sum(-1) > 0.05
            ft = int(np.argmax(t))
            palm = np.asarray(palm_of(jnp.asarray(act[a + ft : a + ft + 1, : rc.NUM_JOINTS])))[0]
            cube = init[i][:2]  # an initial state starts with the cube's x, y (envs.tasks.pick_place)
            offs.append((palm[0] - cube[0] - PALM_X, palm[1] - cube[1]))
            clos.append(closure(act[a + ft : b]))
            corrected.append(cor[a:b].any())
        corrected = np.asarray(corrected)
        describe(f"demos {sys.argv[2]} (all)", offs, clos, None)
        describe("   with a correction", np.asarray(offs)[corrected], [c for c, k in zip(clos, corrected) if k], None)
        describe("   without", np.asarray(offs)[~corrected], [c for c, k in zip(clos, corrected) if not k], None)
    else:
        for path in sys.argv[2:]:
            d = np.load(path)
            cube, tact, succ, act = d["cube"], d["tact"], d["succ"], d["action"]
            offs, clos, ok = [], [], []
            for w in range(succ.shape[1]):
                t = tact[:, w] > 0.05
                if not t.any():
                    continue
                ft = int(np.argmax(t))
                palm = np.asarray(palm_of(jnp.asarray(act[ft : ft + 1, w, : rc.NUM_JOINTS])))[0]
                offs.append((palm[0] - cube[ft, w, 0] - PALM_X, palm[1] - cube[ft, w, 1]))
                clos.append(closure(act[ft:, w]))
                ok.append(bool(succ[-1, w]))
            ok = np.asarray(ok)
            describe(path, offs, clos, ok)
            o = np.asarray(offs)
            print(
                f"   |y| at first touch, successes: {np.mean(np.abs(o[ok, 1])):.4f}, failures: {np.mean(np.abs(o[~ok, 1])):.4f}"
            )


if __name__ == "__main__":
    main()
