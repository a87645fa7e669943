"""Tactile simulation cost per control step: ``python -m rgbs_jax.bench.tactile [--quick]``.

Measures :func:`rgbs_jax.tactile.simulate_tactile` (FK of the hand sample points, cube SDF,
contact forces, 44 node readings) on the project robot (``envs/xml/pick_place.xml``), jitted and
vmapped over W worlds, against a baseline measured in the same run on the same inputs: a
vectorised NumPy (float64) implementation of the same model, looped over worlds (what a
per-world CPU tactile simulator costs). The NumPy result also checks the JAX one (max abs
difference of the readings is printed). With ``--physics`` it also times one ``mjx.step``
(MuJoCo Warp) of the same batch, to show the tactile cost relative to physics (compiles Warp
kernels: ~25 s on a cold CPU cache).

Reports the median wall time per call after a warm-up call that compiles
(``block_until_ready``), and the ratio baseline / JAX.

This module is a benchmark, not a test; it is not traced code (timing, printing).
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from rgbs_jax.tactile import contact as contact_lib
from rgbs_jax.tactile import sample_points as sp
from rgbs_jax.tactile import sdf as sdf_lib


def _robot_setup(max_points: int):
    from envs.robot import constants as rc  # pylint: disable=import-outside-toplevel

    m = mujoco.MjModel.from_xml_path(str(rc.XML_DIR / "pick_place.xml"))
    nodes = sp.tactile_node_sites(m, rc.TACTILE_NODE_NAMES)
    tips = {f"{f}_distal": 0.006 for f in rc.TIP_NAMES}
    samples = sp.build_surface_samples(
        m, rc.HAND_BODY_NAMES, spacing=0.010, body_spacing=tips, max_points=max_points, nodes=nodes
    )
    cube = sdf_lib.shape_from_mujoco_geoms(m, "cube")
    return m, rc, samples, cube


def _random_states(m, rc, worlds: int, seed: int):
    """(W, ...) xpos, xmat, cvel, subtree_com: hand near home, cube pressed onto a random fingertip."""
    rng = np.random.default_rng(seed)
    d = mujoco.MjData(m)
    q_cube = m.jnt_qposadr[m.body("cube").jntadr[0]]
    out = {k: [] for k in ("xpos", "xmat", "cvel", "subtree_com")}
    for _ in range(worlds):
        d.qpos[:] = m.qpos0
        d.qpos[: rc.NUM_ARM_JOINTS] = rc.ARM_HOME
        d.qpos[rc.NUM_ARM_JOINTS : rc.NUM_JOINTS] = rng.uniform(0.0, 0.3, rc.NUM_HAND_JOINTS)
        d.qvel[:] = rng.normal(size=m.nv) * 0.05
        mujoco.mj_kinematics(m, d)
        tip = rc.TIP_NAMES[rng.integers(len(rc.TIP_NAMES))]
        b = m.body(f"{tip}_distal").id
        rot = d.xmat[b].reshape(3, 3)
        out_dir = (-1.0 if tip == "thumb" else 1.0) * rot[:, 0]
        d.qpos[q_cube : q_cube + 3] = d.xpos[b] + rot @ [0, 0, 0.03] + out_dir * (0.037 - rng.uniform(0, 0.002))
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.reshape(-1))
        d.qpos[q_cube + 3 : q_cube + 7] = quat
        mujoco.mj_forward(m, d)
        for k in out:
            out[k].append(np.array(getattr(d, k)))
    return {k: np.stack(v) for k, v in out.items()}


def numpy_tactile(samples, cube, xpos, xmat, cvel, subtree_com, cfg):
    """Baseline: the same model in NumPy float64 for one world; returns (44,) readings."""
    rot = xmat.reshape(-1, 3, 3)
    b, r = samples.body_id, samples.root_id
    pts = xpos[b] + np.einsum("pij,pj->pi", rot[b], samples.local_pos)
    vel = cvel[b, 3:] + np.cross(cvel[b, :3], pts - subtree_com[r])
    ob = cube.body_id
    local = (pts - xpos[ob]) @ rot[ob]
    best_d, best_n = None, None
    for part in cube.parts:
        if part.kind != "box":
            raise ValueError(f"numpy_tactile baseline handles boxes only, got {part.kind!r}")
        pm = np.zeros(9)
        mujoco.mju_quat2Mat(pm, np.asarray(part.quat, np.float64))
        pm = pm.reshape(3, 3)
        q = (local - part.pos) @ pm
        h = np.asarray(part.size, np.float64)
        a = np.abs(q) - h
        outside = np.maximum(a, 0.0)
        od = np.linalg.norm(outside, axis=-1)
        dist = od + np.minimum(a.max(-1), 0.0)
        sgn = np.where(q >= 0, 1.0, -1.0)
        face = np.eye(3)[a.argmax(-1)] * sgn
        n = np.where(od[:, None] > 0, sgn * outside / np.maximum(od, 1e-300)[:, None], face)
        n = n @ pm.T @ rot[ob].T
        if best_d is None:
            best_d, best_n = dist, n
        else:
            closer = dist < best_d
            best_d, best_n = np.where(closer, dist, best_d), np.where(closer[:, None], n, best_n)
    v_obj = cvel[ob, 3:] + np.cross(cvel[ob, :3], pts - subtree_com[cube.root_id])
    rel = vel - v_obj
    vn = np.sum(rel * best_n, -1)
    active = best_d < cfg.band
    fn = np.where(active, np.maximum(0.0, cfg.stiffness * (cfg.band - best_d) - cfg.damping * vn), 0.0)
    vt = rel - vn[:, None] * best_n
    ft = -(cfg.friction * fn / np.sqrt(np.sum(vt * vt, -1) + cfg.slip_velocity**2))[:, None] * vt
    mag = np.linalg.norm(fn[:, None] * best_n + ft, axis=-1)
    value = mag if cfg.reading == "total" else fn
    keep = samples.node_index >= 0
    total = np.bincount(samples.node_index[keep], weights=value[keep], minlength=cfg.num_nodes)
    limit = np.asarray(cfg.node_limit, np.float64)
    return np.minimum(total, limit) if cfg.saturation == "clip" else limit * np.tanh(total / limit)


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(
    worlds=(1, 16, 256), max_points=(256, 512), repeats: int = 10, physics: bool = False, seed: int = 0
) -> list[dict]:
    """Time the tactile step for each (points, worlds); prints a table and returns its rows."""
    cfg = contact_lib.TactileConfig()
    rows = []
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()})")
    print(
        f"{'points':>6} {'worlds':>6} {'jax ms':>9} {'numpy ms':>9} {'ratio':>7} "
        f"{'max|dr| N':>9}" + (f" {'mjx.step ms':>11}" if physics else "")
    )
    for mp in max_points:
        m, rc, samples, cube = _robot_setup(mp)
        step_fn = jax.jit(
            jax.vmap(lambda xp, xm, cv, sc: contact_lib.simulate_tactile(samples, cube, xp, xm, cv, sc, cfg)[1])
        )
        for w in worlds:
            st = _random_states(m, rc, w, seed)
            args = [jnp.asarray(st[k], jnp.float32) for k in ("xpos", "xmat", "cvel", "subtree_com")]
            jax_out = np.asarray(jax.block_until_ready(step_fn(*args)))  # compile
            t_jax = _median_time(lambda: step_fn(*args), repeats)

            def baseline():
                return np.stack(
                    [
                        numpy_tactile(
                            samples, cube, st["xpos"][i], st["xmat"][i], st["cvel"][i], st["subtree_com"][i], cfg
                        )
                        for i in range(w)
                    ]
                )

            ref = baseline()
            t_np = _median_time(baseline, max(1, repeats // 2))
            row = dict(
                points=samples.num_points,
                worlds=w,
                jax_ms=1e3 * t_jax,
                numpy_ms=1e3 * t_np,
                ratio=t_np / t_jax,
                max_abs_diff=float(np.abs(jax_out - ref).max()),
            )
            line = (
                f"{row['points']:>6} {w:>6} {row['jax_ms']:>9.3f} {row['numpy_ms']:>9.3f} "
                f"{row['ratio']:>7.1f} {row['max_abs_diff']:>9.2e}"
            )
            if physics:
                row["mjx_step_ms"] = 1e3 * _mjx_step_time(m, w, repeats)
                line += f" {row['mjx_step_ms']:>11.3f}"
            print(line)
            rows.append(row)
    return rows


def _mjx_step_time(m, worlds: int, repeats: int) -> float:
    from mujoco import mjx  # pylint: disable=import-outside-toplevel

    mx = mjx.put_model(m, impl="warp")
    dx = jax.vmap(lambda _: mjx.make_data(mx, impl="warp"))(jnp.arange(worlds))
    step = jax.jit(jax.vmap(lambda d: mjx.step(mx, d)))
    jax.block_until_ready(step(dx))
    return _median_time(lambda: step(dx), repeats)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes for a 2-core CPU")
    parser.add_argument("--physics", action="store_true", help="also time mjx.step (MuJoCo Warp)")
    args = parser.parse_args(argv)
    if args.quick:
        run(worlds=(1, 8), max_points=(256,), repeats=5, physics=args.physics)
    else:
        run(physics=args.physics)


if __name__ == "__main__":
    main()
