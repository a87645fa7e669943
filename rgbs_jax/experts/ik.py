"""Inverse kinematics of the palm: damped least squares on the site Jacobian, in pure JAX.

The arm's 6 joints place the `palm_center` site at a target position and orientation; the 16 hand
joints are held. One call runs a fixed number of DLS iterations (unrolled, jit/vmap friendly),
warm-started from the given joints (the previous command), so a target that moves a little per
control step is tracked to sub-millimetre accuracy with 2-4 iterations.

    e = [p* - p(q); rot_err(R*, R(q))]           (6,)   metres, radians
    dq = J^T (J J^T + lambda^2 I)^-1 e          J = d[p; omega]/dq_arm  (6, 6)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.robot import constants as rc
from rgbs_jax.kinematics import KinematicChain, site_jacobian, site_pose


def rotation_error(target_rot: jax.Array, rot: jax.Array) -> jax.Array:
    """(3,) world-frame rotation vector taking `rot` towards `target_rot` (both (3, 3)).

    Uses 0.5 * sum_i rot[:, i] x target_rot[:, i], equal to sin(angle) * axis: exact direction,
    magnitude ~ angle for small errors (enough for DLS iterations).
    """
    return 0.5 * jnp.sum(jnp.cross(rot.T, target_rot.T), axis=0)


def rot_z(angle) -> jax.Array:
    """(3, 3) rotation by `angle` (rad) about world +z."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def solve_ik(
    chain: KinematicChain,
    q0: jax.Array,
    target_pos: jax.Array,
    target_rot: jax.Array,
    *,
    site: str = rc.PALM_SITE,
    iters: int = 3,
    damping: float = 0.02,
    max_step: float = 0.25,
    rot_weight: float = 0.5,
    joint_low=None,
    joint_high=None,
) -> jax.Array:
    """Arm joints that put `site` at `target_pos` (3,) [m] with orientation `target_rot` (3, 3).

    Args:
      chain: the robot's `KinematicChain`.
      q0: (22,) warm start [rad]; the hand joints (6..21) are kept.
      target_pos, target_rot: the site's target pose (world frame).
      site: the controlled site.
      iters: DLS iterations (unrolled).
      damping: lambda of the damped least squares (in metres-equivalent units).
      max_step: per-iteration cap on |dq| (rad), keeps far targets stable.
      rot_weight: metres per radian of orientation error in the objective.
      joint_low, joint_high: optional (22,) joint limits [rad] the result is clipped to.

    Returns:
      (22,) joints: q0 with the 6 arm joints solved.
    """
    q = jnp.asarray(q0, jnp.float32)
    target_pos = jnp.asarray(target_pos, jnp.float32)
    target_rot = jnp.asarray(target_rot, jnp.float32)
    if q.shape != (rc.NUM_JOINTS,):
        raise ValueError(f"q0 must have shape ({rc.NUM_JOINTS},), got {q.shape}")
    if target_pos.shape != (3,) or target_rot.shape != (3, 3):
        raise ValueError(
            f"target_pos must be (3,) and target_rot (3, 3), got {target_pos.shape} and {target_rot.shape}"
        )
    w = jnp.asarray([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight], jnp.float32)
    n = rc.NUM_ARM_JOINTS
    for _ in range(iters):
        pos, rot = site_pose(chain, q, site)
        e = jnp.concatenate([target_pos - pos, rotation_error(target_rot, rot)]) * w
        jac = site_jacobian(chain, q, site)[:, :n] * w[:, None]  # (6, 6)
        jjt = jac @ jac.T + damping**2 * jnp.eye(6, dtype=jnp.float32)
        dq = jac.T @ jnp.linalg.solve(jjt, e)
        dq = dq * jnp.minimum(1.0, max_step / (jnp.linalg.norm(dq) + 1e-9))
        q = q.at[:n].add(dq)
        if joint_low is not None:
            q = jnp.clip(q, joint_low, joint_high)
    return q


def pose_error(
    chain: KinematicChain, q: jax.Array, target_pos: jax.Array, target_rot: jax.Array, site: str = rc.PALM_SITE
) -> tuple[jax.Array, jax.Array]:
    """(position error [m], orientation error [rad]) of `site` at joints `q` w.r.t. the target."""
    pos, rot = site_pose(chain, q, site)
    cos = jnp.clip((jnp.trace(rot.T @ target_rot) - 1.0) / 2.0, -1.0, 1.0)
    return jnp.linalg.norm(pos - target_pos), jnp.arccos(cos)
