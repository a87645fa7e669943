"""Forward kinematics of the robot in pure JAX, from joint angles alone.

The real-robot runtime has joint readings, not a simulator state; the paper's Eq. 2
(P_i = FK(s_t, L_i)) places each tactile node from its link's pose and fixed local offset. This
module extracts the robot's kinematic tree from the MuJoCo model once (`KinematicChain`, plain
arrays that serialise to JSON for the exported artifact) and evaluates it with `jnp` only, so the
same function serves the runtime (no MuJoCo needed), the scripted experts' inverse kinematics
(`jax.jacfwd` of `site_pose`), and tests against `mujoco.mj_kinematics`.

Conventions follow MuJoCo: `body_quat` is (w, x, y, z); a body's frame is its parent's frame moved by
`body_pos` and rotated by `body_quat`, then by its hinge joint about `jnt_axis` through `jnt_pos`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from rgbs_jax import precise


@dataclasses.dataclass(frozen=True)
class KinematicChain:
    """The robot's kinematic tree (world = body 0, then the robot's bodies in MuJoCo's order).

    Attributes:
      body_names: (B,) names; parent: (B,) parent index (-1 for the world).
      body_pos: (B, 3), body_quat: (B, 4) pose in the parent frame.
      joint_index: (B,) index into the 22-vector q of the body's hinge joint, -1 if welded.
      jnt_axis: (B, 3) hinge axis, jnt_pos: (B, 3) hinge anchor, in the body frame.
      site_names: (S,) named points; site_body: (S,) body index; site_pos: (S, 3) local offset (m).
    """

    body_names: tuple
    parent: np.ndarray
    body_pos: np.ndarray
    body_quat: np.ndarray
    joint_index: np.ndarray
    jnt_axis: np.ndarray
    jnt_pos: np.ndarray
    site_names: tuple
    site_body: np.ndarray
    site_pos: np.ndarray

    @classmethod
    def from_mujoco(
        cls, mj_model, site_names=rc.TACTILE_NODE_NAMES + rc.FINGERTIP_SITES + (rc.PALM_SITE,)
    ) -> KinematicChain:
        """Reads the robot's subtree (the body holding joint1 and everything below) from a model."""
        import mujoco  # pylint: disable=import-outside-toplevel

        root = int(mj_model.jnt_bodyid[mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, rc.JOINT_NAMES[0])])
        root = int(mj_model.body_parentid[root])  # the robot's base body
        keep = [0] + [b for b in range(1, mj_model.nbody) if _descends(mj_model, b, root)]
        index = {b: i for i, b in enumerate(keep)}
        joint_of_body = {}
        for j, name in enumerate(rc.JOINT_NAMES):
            jid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name)
            if mj_model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"joint {name!r} is not a hinge")
            b = int(mj_model.jnt_bodyid[jid])
            if b in joint_of_body:
                raise ValueError(f"body {mj_model.body(b).name!r} has more than one joint")
            joint_of_body[b] = (j, jid)
        B = len(keep)
        joint_index = np.full((B,), -1, np.int32)
        axis = np.zeros((B, 3), np.float32)
        anchor = np.zeros((B, 3), np.float32)
        for b, (j, jid) in joint_of_body.items():
            joint_index[index[b]] = j
            axis[index[b]] = mj_model.jnt_axis[jid]
            anchor[index[b]] = mj_model.jnt_pos[jid]
        site_ids = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, n) for n in site_names]
        missing = [n for n, s in zip(site_names, site_ids) if s < 0]
        if missing:
            raise ValueError(f"model lacks sites {missing}")
        return cls(
            body_names=tuple(mj_model.body(b).name for b in keep),
            parent=np.array([-1] + [index[int(mj_model.body_parentid[b])] for b in keep[1:]], np.int32),
            body_pos=np.asarray(mj_model.body_pos[keep], np.float32),
            body_quat=np.asarray(mj_model.body_quat[keep], np.float32),
            joint_index=joint_index,
            jnt_axis=axis,
            jnt_pos=anchor,
            site_names=tuple(site_names),
            site_body=np.array([index[int(mj_model.site_bodyid[s])] for s in site_ids], np.int32),
            site_pos=np.asarray(mj_model.site_pos[site_ids], np.float32),
        )

    def to_dict(self) -> dict:
        """JSON-able form (for manifests)."""
        return {
            f.name: (list(v) if isinstance(v, tuple) else np.asarray(v).tolist())
            for f in dataclasses.fields(self)
            for v in [getattr(self, f.name)]
        }

    @classmethod
    def from_dict(cls, d: dict) -> KinematicChain:
        names = {f.name for f in dataclasses.fields(cls)}
        if set(d) != names:
            raise ValueError(f"kinematic chain fields must be {sorted(names)}, got {sorted(d)}")
        ints = {"parent", "joint_index", "site_body"}
        kw = {
            k: (tuple(v) if k in ("body_names", "site_names") else np.asarray(v, np.int32 if k in ints else np.float32))
            for k, v in d.items()
        }
        return cls(**kw)

    def site_index(self, name: str) -> int:
        if name not in self.site_names:
            raise ValueError(f"unknown site {name!r}; known: {list(self.site_names)}")
        return self.site_names.index(name)


def _descends(mj_model, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = int(mj_model.body_parentid[body])
    return ancestor == 0


def _axis_rotation(axis: np.ndarray, angle):
    """(3, 3) rotation by `angle` about the constant unit `axis` (Rodrigues)."""
    axis = np.asarray(axis, np.float64)
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    kk = k @ k
    return (
        jnp.eye(3)
        + jnp.sin(angle) * jnp.asarray(k, jnp.float32)
        + (1.0 - jnp.cos(angle)) * jnp.asarray(kk, jnp.float32)
    )


def _quat_to_mat_np(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def forward_kinematics(chain: KinematicChain, q):
    """World poses of every body of the chain.

    Args:
      chain: the robot's `KinematicChain` (static structure, unrolled at trace time).
      q: (22,) joint angles (rad) in `JOINT_NAMES` order.

    Returns:
      xpos (B, 3) and xmat (B, 3, 3), like MuJoCo's `data.xpos` / `data.xmat` for these bodies.
    """
    q = jnp.asarray(q, jnp.float32)
    if q.shape != (rc.NUM_JOINTS,):
        raise ValueError(f"q must have shape ({rc.NUM_JOINTS},), got {q.shape}")
    pos = [jnp.zeros(3, jnp.float32)]
    mat = [jnp.eye(3, dtype=jnp.float32)]
    for b in range(1, len(chain.body_names)):
        p = int(chain.parent[b])
        xp = pos[p] + precise.matmul(mat[p], jnp.asarray(chain.body_pos[b]))
        xr = precise.matmul(mat[p], jnp.asarray(_quat_to_mat_np(chain.body_quat[b]), jnp.float32))
        j = int(chain.joint_index[b])
        if j >= 0:
            anchor = xp + precise.matmul(xr, jnp.asarray(chain.jnt_pos[b]))
            xr = precise.matmul(xr, _axis_rotation(chain.jnt_axis[b], q[j]))
            xp = anchor - precise.matmul(xr, jnp.asarray(chain.jnt_pos[b]))
        pos.append(xp)
        mat.append(xr)
    return jnp.stack(pos), jnp.stack(mat)


def site_positions(chain: KinematicChain, q, sites=None):
    """(S, 3) world positions of the chain's sites (default: all, in `chain.site_names` order)."""
    xpos, xmat = forward_kinematics(chain, q)
    idx = np.arange(len(chain.site_names)) if sites is None else np.asarray([chain.site_index(s) for s in sites])
    body = chain.site_body[idx]
    return xpos[body] + precise.einsum("sij,sj->si", xmat[body], jnp.asarray(chain.site_pos[idx]))


def tactile_node_positions(chain: KinematicChain, q):
    """(44, 3) world positions of the tactile nodes from joint angles (paper Eq. 2)."""
    return site_positions(chain, q, rc.TACTILE_NODE_NAMES)


def site_pose(chain: KinematicChain, q, site: str):
    """World position (3,) and rotation (3, 3) of one site (sites take their body's orientation)."""
    xpos, xmat = forward_kinematics(chain, q)
    i = chain.site_index(site)
    b = int(chain.site_body[i])
    return xpos[b] + precise.matmul(xmat[b], jnp.asarray(chain.site_pos[i], jnp.float32)), xmat[b]


def site_jacobian(chain: KinematicChain, q, site: str):
    """(6, 22) Jacobian of a site's [position; rotation] (world frame) w.r.t. q, by `jax.jacfwd`.

    The rotational rows are the angular velocity, omega = J_r q_dot, recovered from dR/dq:
    [omega]_x = (dR/dq) R^T.
    """
    (pos, rot) = site_pose(chain, q, site)
    jp, dR = jax.jacfwd(lambda qq: site_pose(chain, qq, site))(q)  # (3, 22), (3, 3, 22)
    del pos
    w = precise.einsum("ikn,jk->ijn", dR, rot)
    jr = jnp.stack([w[2, 1], w[0, 2], w[1, 0]])
    return jnp.concatenate([jp, jr], 0)
