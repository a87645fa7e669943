"""Hand-surface sample points: built once from an ``MjModel`` (NumPy), moved by FK at run time (JAX).

A :class:`SurfaceSamples` is a fixed set of ``P`` points on the collision geoms (sphere, capsule,
cylinder, box) of the chosen hand bodies, each stored as (body id, offset in the body frame, outward
surface normal in the body frame). The points are laid out deterministically and roughly uniformly
with a target ``spacing`` (m): Fibonacci spirals on spheres and hemispherical caps, staggered rings
on cylinder and capsule sides, sunflower disks on cylinder caps, cell-centred grids on box faces.
Points buried inside another collision geom of the same body are dropped (they can never touch).

Tactile nodes. Each sample point carries ``node_index``: the tactile node whose region it belongs
to, i.e. the nearest node site (by Euclidean distance in the body frame) among the nodes attached to
the same body, optionally only within ``max_node_distance`` and only among nodes whose surface faces
the same way (``min_normal_dot``). Points on bodies with no node (or excluded by those limits) get
``-1``: they still produce dense contacts (for saliency rendering) but add
to no node reading. Node sites are given by name in node order (the robot's public tactile order),
or found as sites named ``tactile_<i>_<name>`` ordered by ``i`` (0..N-1, every index once).

Velocities. MuJoCo's ``cvel[b]`` is the body's 6-D velocity (angular; linear) in world orientation,
with the linear part taken at the point ``subtree_com[body_rootid[b]]`` (see ``mj_objectVelocity``,
which shifts it with ``mju_transformSpatial`` from that point). The velocity of a world point ``p``
rigidly attached to body ``b`` is therefore ``cvel[b,3:] + cvel[b,:3] x (p - subtree_com[root(b)])``
(checked against finite differences of ``mj_kinematics`` positions, and against
``mj_objectVelocity``, which for a body reports it at the body's CoM ``xipos``, not at ``xpos``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from rgbs_jax import precise
from rgbs_jax.tactile import sdf as sdf_lib

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))


@struct.dataclass
class SurfaceSamples:
    """P hand-surface sample points (a pytree of arrays; ``spacing`` is static metadata).

    Attributes:
      body_id: (P,) int32 body carrying each point.
      root_id: (P,) int32 ``body_rootid`` of that body (for ``cvel``/``subtree_com``).
      geom_id: (P,) int32 geom the point was sampled on.
      local_pos: (P, 3) float32 point in the body frame (m).
      local_normal: (P, 3) float32 outward surface normal in the body frame (unit).
      node_index: (P,) int32 tactile node of the point, -1 for none.
      spacing: the spacing (m) actually used (larger than requested if ``max_points`` forced it).
    """

    body_id: np.ndarray
    root_id: np.ndarray
    geom_id: np.ndarray
    local_pos: np.ndarray
    local_normal: np.ndarray
    node_index: np.ndarray
    spacing: float = struct.field(pytree_node=False, default=0.0)

    @property
    def num_points(self) -> int:
        return int(self.body_id.shape[0])


class NodeSites(NamedTuple):
    """Tactile node sites in node order: body (N,) int, local position (N, 3) m, names (N,)."""

    body_id: np.ndarray
    local_pos: np.ndarray
    names: tuple[str, ...]


# ---------------------------------------------------------------------------------------------
# surface layouts in the geom frame (NumPy); each returns (points (n,3), normals (n,3))


def _count(area: float, spacing: float, minimum: int = 1) -> int:
    return max(minimum, int(round(area / spacing**2)))


def _fib_sphere(n: int, z_lo: float = -1.0, z_hi: float = 1.0) -> np.ndarray:
    """n unit vectors evenly spread over the zone z in [z_lo, z_hi] (Archimedes: uniform in z)."""
    i = np.arange(n) + 0.5
    z = z_hi - (z_hi - z_lo) * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = _GOLDEN_ANGLE * np.arange(n)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _side(radius: float, half: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Staggered rings on the lateral surface of a z-aligned cylinder of half-height ``half``."""
    n_around = max(4, int(round(2 * np.pi * radius / spacing)))
    n_rows = max(1, int(round(2 * half / spacing)))
    z = -half + (np.arange(n_rows) + 0.5) * (2 * half / n_rows)
    phi = 2 * np.pi * (np.arange(n_around)[None, :] + 0.5 * (np.arange(n_rows)[:, None] % 2))
    phi = (phi / n_around).reshape(-1)
    z = np.repeat(z, n_around)
    normal = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)
    return normal * [radius, radius, 0.0] + np.stack([0 * z, 0 * z, z], -1), normal


def _surface_sphere(radius, spacing):
    n = _fib_sphere(_count(4 * np.pi * radius**2, spacing, 4))
    return radius * n, n


def _surface_capsule(radius, half_length, spacing):
    pts, nrm = _side(radius, half_length, spacing)
    cap = _fib_sphere(_count(2 * np.pi * radius**2, spacing, 2), 0.0, 1.0)
    top = (radius * cap + [0, 0, half_length], cap)
    bot_n = cap * [1, 1, -1]
    bot = (radius * bot_n - [0, 0, half_length], bot_n)
    return np.concatenate([pts, top[0], bot[0]]), np.concatenate([nrm, top[1], bot[1]])


def _surface_cylinder(radius, half_height, spacing):
    pts, nrm = _side(radius, half_height, spacing)
    n = _count(np.pi * radius**2, spacing)
    i = np.arange(n)
    rho = radius * np.sqrt((i + 0.5) / n)
    phi = _GOLDEN_ANGLE * i
    disk = np.stack([rho * np.cos(phi), rho * np.sin(phi), np.zeros(n)], -1)
    up = np.tile([0.0, 0.0, 1.0], (n, 1))
    return (
        np.concatenate([pts, disk + [0, 0, half_height], disk - [0, 0, half_height]]),
        np.concatenate([nrm, up, -up]),
    )


def _surface_box(half, spacing):
    pts, nrm = [], []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        na = max(1, int(round(2 * half[a] / spacing)))
        nb = max(1, int(round(2 * half[b] / spacing)))
        ua = -half[a] + (np.arange(na) + 0.5) * (2 * half[a] / na)
        ub = -half[b] + (np.arange(nb) + 0.5) * (2 * half[b] / nb)
        ga, gb = np.meshgrid(ua, ub, indexing="ij")
        for sign in (1.0, -1.0):
            p = np.zeros((na * nb, 3))
            p[:, a], p[:, b], p[:, axis] = ga.ravel(), gb.ravel(), sign * half[axis]
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(p)
            nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm)


def geom_surface_points(kind: str, size, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (n, 3) and outward normals (n, 3) on a primitive, in its geom frame (MJCF sizes)."""
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0 m, got {spacing}")
    size = np.asarray(size, np.float64)
    if kind == "sphere":
        return _surface_sphere(size[0], spacing)
    if kind == "capsule":
        return _surface_capsule(size[0], size[1], spacing)
    if kind == "cylinder":
        return _surface_cylinder(size[0], size[1], spacing)
    if kind == "box":
        return _surface_box(size[:3], spacing)
    raise ValueError(f"geom_surface_points: kind must be sphere, capsule, cylinder or box, got {kind!r}")


# ---------------------------------------------------------------------------------------------
# set-up from an MjModel


def tactile_node_sites(
    mj_model: mujoco.MjModel, names: Sequence[str] | None = None, *, prefix: str = "tactile_"
) -> NodeSites:
    """Tactile node sites in node order.

    Args:
      mj_model: the compiled model.
      names: the node sites' names in node order (e.g. the robot's ``TACTILE_NODE_NAMES``). If None,
        sites named ``{prefix}<i>_<name>`` are used, ordered by ``i`` (must be 0..N-1, unique).
    """
    if names is not None:
        if isinstance(names, str):
            raise TypeError(f"tactile_node_sites: names must be a sequence of site names, got {names!r}")
        if len(set(names)) != len(names):
            raise ValueError(f"tactile_node_sites: names contains duplicates: {list(names)}")
        sites = []
        for name in names:
            s = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, name)
            if s < 0:
                raise ValueError(f"tactile_node_sites: no site named {name!r} in the model")
            sites.append(s)
        ordered = tuple(names)
    else:
        pattern = re.compile(rf"^{re.escape(prefix)}(\d+)_(.+)$")
        found = {}
        for s in range(mj_model.nsite):
            name = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_SITE, s) or ""
            match = pattern.match(name)
            if match is None:
                continue
            i = int(match.group(1))
            if i in found:
                raise ValueError(f"tactile_node_sites: node index {i} used twice ({found[i][1]!r}, {name!r})")
            found[i] = (s, name)
        if not found:
            raise ValueError(f"tactile_node_sites: no site named {prefix}<i>_<name> in the model")
        if sorted(found) != list(range(len(found))):
            missing = sorted(set(range(max(found) + 1)) - set(found))
            raise ValueError(f"tactile_node_sites: node indices must be 0..N-1; missing {missing}")
        sites = [found[i][0] for i in range(len(found))]
        ordered = tuple(found[i][1] for i in range(len(found)))
    return NodeSites(
        body_id=np.asarray(mj_model.site_bodyid[sites], np.int32),
        local_pos=np.asarray(mj_model.site_pos[sites], np.float64),
        names=ordered,
    )


def assign_nodes(
    body_id: np.ndarray,
    local_pos: np.ndarray,
    nodes: NodeSites,
    max_node_distance: float | None = None,
    *,
    local_normal: np.ndarray | None = None,
    node_normal: np.ndarray | None = None,
    min_normal_dot: float | None = None,
) -> np.ndarray:
    """Node of each point: the nearest node site on the same body (body-frame distance), else -1.

    Args:
      body_id: (P,) body of each point. local_pos: (P, 3) point in its body frame (m).
      nodes: node sites.
      max_node_distance: if given (m), points farther than this from every node of their body
        get -1.
      local_normal: (P, 3) outward normals of the points, body frame; needed for ``min_normal_dot``.
      node_normal: (N, 3) outward surface normal at each node site, body frame (see
        ``node_surface_normals``); needed for ``min_normal_dot``.
      min_normal_dot: if given, a point may only join a node whose surface faces the same way:
        ``dot(point normal, node normal) >= min_normal_dot`` (0.0 keeps the back of a fingertip off
        its pad taxels).
    Returns:
      (P,) int32 node indices in [-1, N).
    """
    body_id = np.asarray(body_id)
    local_pos = np.asarray(local_pos, np.float64)
    if max_node_distance is not None and not max_node_distance > 0:
        raise ValueError(f"max_node_distance must be > 0 m or None, got {max_node_distance}")
    same = body_id[:, None] == np.asarray(nodes.body_id)[None, :]  # (P, N)
    dist = np.linalg.norm(local_pos[:, None, :] - np.asarray(nodes.local_pos)[None], axis=-1)
    dist = np.where(same, dist, np.inf)
    if min_normal_dot is not None:
        if local_normal is None or node_normal is None:
            raise ValueError("assign_nodes: min_normal_dot needs local_normal and node_normal")
        if not -1.0 <= min_normal_dot <= 1.0:
            raise ValueError(f"min_normal_dot must be in [-1, 1], got {min_normal_dot}")
        facing = np.asarray(local_normal) @ np.asarray(node_normal).T >= min_normal_dot  # (P, N)
        dist = np.where(facing, dist, np.inf)
    if max_node_distance is not None:
        dist = np.where(dist <= max_node_distance, dist, np.inf)
    best = np.argmin(dist, axis=1)
    has = np.isfinite(dist[np.arange(len(best)), best]) if len(best) else np.zeros(0, bool)
    return np.where(has, best, -1).astype(np.int32)


def node_surface_normals(mj_model: mujoco.MjModel, nodes: NodeSites, *, collision_only: bool = True) -> np.ndarray:
    """(N, 3) outward normal, in the body frame, of the node's link surface nearest to each site.

    It is the gradient of the signed distance of the union of the body's collision geoms at the
    site (exact for sites on or near the surface).
    """
    out = np.zeros((len(nodes.names), 3))
    for k, (b, pos) in enumerate(zip(nodes.body_id, nodes.local_pos)):
        parts = []
        for g in np.nonzero(mj_model.geom_bodyid == b)[0]:
            if collision_only and mj_model.geom_contype[g] == 0 and mj_model.geom_conaffinity[g] == 0:
                continue
            kind = sdf_lib._MJ_KIND.get(int(mj_model.geom_type[g]))
            if kind is not None and kind != "plane":
                parts.append(
                    sdf_lib.make_primitive(kind, mj_model.geom_size[g], mj_model.geom_pos[g], mj_model.geom_quat[g])
                )
        if not parts:
            raise ValueError(f"node_surface_normals: node {nodes.names[k]!r} is on a body without collision geoms")
        _, n = sdf_lib.shape_sdf(jnp.asarray(pos, jnp.float32), sdf_lib.Shape(parts=tuple(parts)))
        out[k] = np.asarray(n)
    return out


def build_surface_samples(
    mj_model: mujoco.MjModel,
    body_names: Sequence[str],
    *,
    spacing: float = 0.008,
    body_spacing: Mapping[str, float] | None = None,
    max_points: int | None = 600,
    nodes: NodeSites | None = None,
    max_node_distance: float | None = None,
    min_normal_dot: float | None = None,
    collision_only: bool = True,
) -> SurfaceSamples:
    """Sample the collision-geom surfaces of ``body_names`` (NumPy, set-up time; deterministic).

    Args:
      mj_model: the compiled model.
      body_names: bodies whose geoms carry points (e.g. all hand links).
      spacing: target distance between neighbouring points (m).
      body_spacing: optional per-body override of ``spacing`` (e.g. denser on fingertips).
      max_points: if the layout has more points, all spacings are scaled up by a common factor
        until it fits (so the relative density is kept). None: no limit.
      nodes: tactile node sites for ``node_index`` (see ``tactile_node_sites``); None: all -1.
      max_node_distance, min_normal_dot: see ``assign_nodes`` (both None: nearest node on the body).
      collision_only: skip visual-only geoms (``contype == conaffinity == 0``).

    Returns:
      SurfaceSamples with P points (P <= max_points).
    """
    if isinstance(body_names, str):
        raise TypeError(f"body_names must be a sequence of body names, got the string {body_names!r}")
    if len(set(body_names)) != len(body_names):
        raise ValueError(f"build_surface_samples: body_names has duplicates: {list(body_names)}")
    if not spacing > 0:
        raise ValueError(f"spacing must be > 0 m, got {spacing}")
    body_spacing = dict(body_spacing or {})
    for name, s in body_spacing.items():
        if name not in body_names:
            raise ValueError(f"body_spacing names body {name!r}, which is not in body_names")
        if not s > 0:
            raise ValueError(f"body_spacing[{name!r}] must be > 0 m, got {s}")
    if max_points is not None and max_points < 1:
        raise ValueError(f"max_points must be >= 1 or None, got {max_points}")

    geoms = []  # (body_id, geom_id, kind, size, pos, mat, spacing)
    for name in body_names:
        b = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, name)
        if b < 0:
            raise ValueError(f"build_surface_samples: no body named {name!r} in the model")
        for g in np.nonzero(mj_model.geom_bodyid == b)[0]:
            if collision_only and mj_model.geom_contype[g] == 0 and mj_model.geom_conaffinity[g] == 0:
                continue
            kind = sdf_lib._MJ_KIND.get(int(mj_model.geom_type[g]))
            if kind not in ("sphere", "capsule", "cylinder", "box"):
                gname = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_GEOM, g)
                raise ValueError(
                    f"build_surface_samples: geom {g} ({gname!r}) of body {name!r} has type "
                    f"{mujoco.mjtGeom(int(mj_model.geom_type[g])).name}; supported: "
                    "sphere, capsule, cylinder, box"
                )
            mat = np.zeros(9)
            mujoco.mju_quat2Mat(mat, mj_model.geom_quat[g])
            geoms.append(
                (
                    b,
                    int(g),
                    kind,
                    mj_model.geom_size[g].copy(),
                    mj_model.geom_pos[g].copy(),
                    mat.reshape(3, 3),
                    body_spacing.get(name, spacing),
                )
            )
    if not geoms:
        raise ValueError(f"build_surface_samples: bodies {list(body_names)} have no collision geoms")

    scale = 1.0
    for _ in range(60):
        layout = _layout(geoms, scale)
        if max_points is None or len(layout[0]) <= max_points:
            break
        scale *= max(1.01, np.sqrt(len(layout[0]) / max_points))
    else:
        raise ValueError(f"build_surface_samples: cannot fit {max_points=} points")
    body_id, geom_id, pos, normal = layout
    if nodes is None:
        node_index = np.full(len(body_id), -1, np.int32)
    else:
        node_normal = (
            None if min_normal_dot is None else node_surface_normals(mj_model, nodes, collision_only=collision_only)
        )
        node_index = assign_nodes(
            body_id,
            pos,
            nodes,
            max_node_distance,
            local_normal=normal,
            node_normal=node_normal,
            min_normal_dot=min_normal_dot,
        )
    return SurfaceSamples(
        body_id=body_id.astype(np.int32),
        root_id=np.asarray(mj_model.body_rootid[body_id], np.int32),
        geom_id=geom_id.astype(np.int32),
        local_pos=pos.astype(np.float32),
        local_normal=normal.astype(np.float32),
        node_index=node_index,
        spacing=float(spacing * scale),
    )


def _layout(geoms, scale):
    """All points of all geoms at spacings * scale, minus those buried in a same-body geom."""
    body_ids, geom_ids, pos, nrm = [], [], [], []
    for b, g, kind, size, gpos, gmat, s in geoms:
        p, n = geom_surface_points(kind, size, s * scale)
        p = p @ gmat.T + gpos  # geom -> body frame
        n = n @ gmat.T
        keep = np.ones(len(p), bool)
        for b2, g2, kind2, size2, gpos2, gmat2, _ in geoms:
            if b2 == b and g2 != g:
                q = (p - gpos2) @ gmat2  # body -> other geom
                part = sdf_lib.make_primitive(kind2, size2)
                d, _ = sdf_lib.primitive_sdf(jnp.asarray(q, jnp.float32), part)
                keep &= np.asarray(d) > -1e-6
        body_ids.append(np.full(keep.sum(), b))
        geom_ids.append(np.full(keep.sum(), g))
        pos.append(p[keep])
        nrm.append(n[keep])
    return (np.concatenate(body_ids), np.concatenate(geom_ids), np.concatenate(pos), np.concatenate(nrm))


# ---------------------------------------------------------------------------------------------
# run time (JAX): FK of the points and their velocities


def samples_to_world(samples: SurfaceSamples, xpos: jax.Array, xmat: jax.Array) -> jax.Array:
    """World positions (P, 3) of the sample points from body poses.

    Args:
      xpos: (nbody, 3) body origins (MuJoCo/MJX ``xpos``). xmat: (nbody, 3, 3) or (nbody, 9).
    """
    xmat = jnp.reshape(xmat, (-1, 3, 3))
    rot = xmat[samples.body_id]  # (P, 3, 3)
    return xpos[samples.body_id] + precise.einsum("pij,pj->pi", rot, samples.local_pos)


def normals_to_world(samples: SurfaceSamples, xmat: jax.Array) -> jax.Array:
    """World-frame outward hand-surface normals (P, 3) of the sample points."""
    rot = jnp.reshape(xmat, (-1, 3, 3))[samples.body_id]
    return precise.einsum("pij,pj->pi", rot, samples.local_normal)


def point_velocity(points: jax.Array, body_id, root_id, cvel: jax.Array, subtree_com: jax.Array) -> jax.Array:
    """World velocity (..., 3) (m/s) of world points (..., 3) rigidly attached to bodies.

    Args:
      points: (..., 3) world positions. body_id, root_id: int or int array broadcastable to
        points[..., 0] (``body_rootid`` of each body).
      cvel: (nbody, 6) MuJoCo ``cvel`` (angular; linear at ``subtree_com[root]``, world axes).
      subtree_com: (nbody, 3) MuJoCo ``subtree_com``.
    """
    twist = cvel[body_id]
    omega, lin = twist[..., :3], twist[..., 3:]
    return lin + jnp.cross(omega, points - subtree_com[root_id])


def samples_velocity(samples: SurfaceSamples, points: jax.Array, cvel: jax.Array, subtree_com: jax.Array) -> jax.Array:
    """World velocities (P, 3) of the sample points at world positions ``points`` (P, 3)."""
    return point_velocity(points, samples.body_id, samples.root_id, cvel, subtree_com)
