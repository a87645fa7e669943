"""`python -m rgbs_jax.experts.calibrate [--episodes N] [--seed S]`: fits pick_place's grasp map.

The touch expert judges its half-closed grasp (`pick_place.feel`) by mapping what touch gives
(`touch.grasp_features`: readings per digit, which digits touch, how far the joints stopped short
of their command, the contact centroids, all from the tactile readings and the joint angles) to
the cube centre minus the pivot it aimed at. That map is a ridge regression fitted here on MuJoCo
C grasps whose aim is off by a known amount: N episodes, the cube uniform in the demonstration
range, the aim off by U(+-3 cm) in x and U(+-5.5 cm) in y (wider than the demonstrations' noise,
so the map also covers the blind ceiling's large offsets), each run until the check and labelled
with the cube's measured position then. Grasps in which nothing touches are left out of the fit
(touch gives no offset there; the expert searches instead). It prints the held-out error and `GRASP_MAP` to paste into
`rgbs_jax/experts/pick_place.py`. The labels use the true pose; the expert only ever uses the
fitted map, on touch.
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.tasks import pick_place as task
from rgbs_jax.experts import mujoco_check as mc
from rgbs_jax.experts import pick_place as pp
from rgbs_jax.experts.touch import TOUCHING_FEATURES

CALIBRATION_NOISE = (0.03, 0.055)


def grasp_samples(episodes: int, seed: int = 0, progress: bool = True):
    """(features (N, F), labels (N, 2) = cube centre minus pivot at the check [m])."""
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    env = mc.host_env("pick_place")
    script = pp.make_touch_script(noise_share=1.0, noise=CALIBRATION_NOISE, max_corrections=0)
    expert = mc.ScriptedExpert(env, script)
    touch = mc.HostTouch(env)
    feats = jax.jit(lambda es, q, r: pp.implied_offset(expert, es, q, r)[1])
    act, init_from = jax.jit(expert.act_from), jax.jit(expert.init_from)
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(task.TASK.demo_low), np.asarray(task.TASK.demo_high)
    xs, ys = [], []
    for i in tqdm(range(episodes), desc="grasp calibration", disable=not progress):
        init = rng.uniform(lo, hi).astype(np.float32)
        d = mc.start_episode(env, init)
        es = init_from(jax.random.PRNGKey(seed * 100_003 + i), jnp.asarray(d.qpos, jnp.float32), jnp.asarray(init))
        while True:
            r = touch.readings(d)
            q = jnp.asarray(d.qpos, jnp.float32)
            if int(es.phase) == pp._FEEL and int(es.timer) + 1 >= int(es.plan.dur[pp._FEEL]):
                xs.append(np.asarray(feats(es, q[:22], r)))
                ys.append(d.qpos[task.CUBE_QPOS : task.CUBE_QPOS + 2] - np.asarray(es.plan.pivot[:2]))
                break
            es, a = act(es, q, r)
            d.ctrl[:] = np.asarray(a)
            for _ in range(25):
                mujoco.mj_step(env.mj_model, d)
            mujoco.mj_forward(env.mj_model, d)
    return np.asarray(xs, np.float64), np.asarray(ys, np.float64)


def fit_map(x, y, ridge: float = 0.1) -> np.ndarray:
    """(2, F) ridge-regression map from features to offsets."""
    return np.linalg.solve(x.T @ x + ridge * np.eye(x.shape[1]), x.T @ y).T


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=400)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ridge", type=float, default=0.1)
    p.add_argument("--save", default=None, help="also save the samples (.npz)")
    p.add_argument("--load", default=None, help="fit the samples of an earlier --save instead")
    a = p.parse_args(argv)
    if a.episodes < 10:
        p.error(f"--episodes must be >= 10, got {a.episodes}")
    if a.load:
        with np.load(a.load) as f:
            x, y = f["x"], f["y"]
    else:
        x, y = grasp_samples(a.episodes, a.seed)
    if a.save:
        np.savez(a.save, x=x, y=y)
    touched = x[:, TOUCHING_FEATURES].sum(1) > 0
    print(f"{len(x)} grasps, {int(touched.sum())} with a contact (fitted)")
    x, y = x[touched], y[touched]
    n = len(x)
    train = np.arange(n) < int(0.8 * n)
    w = fit_map(x[train], y[train], a.ridge)
    err = x[~train] @ w.T - y[~train]
    print(
        f"held-out ({(~train).sum()} grasps) rmse x {100 * np.sqrt((err[:, 0] ** 2).mean()):.2f} cm,"
        f" y {100 * np.sqrt((err[:, 1] ** 2).mean()):.2f} cm (label std x "
        f"{100 * y[~train, 0].std():.2f}, y {100 * y[~train, 1].std():.2f} cm)"
    )
    w = fit_map(x, y, a.ridge).astype(np.float32)
    lit = np.array2string(w, separator=", ", precision=5, max_line_width=95, floatmode="fixed")
    print("GRASP_MAP = np.array(" + lit.replace("\n", "\n    ") + ", np.float32)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
