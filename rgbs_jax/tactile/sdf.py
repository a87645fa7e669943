"""Exact signed distance functions of MuJoCo primitives, and of objects built from them.

Every primitive SDF works in the primitive's own frame (MuJoCo conventions: capsules and
cylinders along local z, ``size`` as in MJCF) and returns ``(distance (...,), normal (...,3))``:
the signed distance in metres (negative inside) and the outward unit normal, which equals the
gradient of the distance wherever that exists. At the few singular points (the centre of a
sphere, the axis of a capsule, the medial planes of a box) a valid unit normal is still returned
and ``jax.grad`` of the distance stays finite: nothing here produces NaN.

An object is a :class:`Shape`: a union of :class:`Primitive` parts with local poses in the
object body's frame. ``shape_from_mujoco_geoms`` reads one from an ``MjModel`` so the SDF matches
the simulated collision geometry exactly; ``object_sdf`` evaluates it on world-frame points given
the body's ``xpos``/``xmat``. The distance of a union is the minimum over the parts and the normal is
that of the argmin part: exact outside the object; inside a region where parts overlap it is the
depth into the deepest single part, a lower bound of the depth into the union (harmless for contact
forces, which only need shallow penetrations).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from rgbs_jax import precise

KINDS = ("sphere", "capsule", "cylinder", "box", "plane")
_SIZE_ARITY = {"sphere": 1, "capsule": 2, "cylinder": 2, "box": 3, "plane": 0}
_MJ_KIND = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
}


# ---------------------------------------------------------------------------------------------
# numerically safe helpers (finite values and finite gradients at zero)


def _safe_norm(x: jax.Array) -> jax.Array:
    """|x| over the last axis; its gradient at x = 0 is 0 instead of NaN."""
    sq = precise.dot_last(x, x)
    pos = sq > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def _safe_unit(x: jax.Array, fallback: jax.Array) -> jax.Array:
    """x / |x| over the last axis, ``fallback`` (a unit vector, broadcastable) where x = 0."""
    n = _safe_norm(x)[..., None]
    pos = n > 0.0
    return jnp.where(pos, x / jnp.where(pos, n, 1.0), fallback)


def _sign(x: jax.Array) -> jax.Array:
    """sign(x) with sign(0) = +1 (so normals are never zero)."""
    return jnp.where(x >= 0.0, 1.0, -1.0)


# ---------------------------------------------------------------------------------------------
# primitives in their own frame; p: (..., 3) metres


def sdf_sphere(p: jax.Array, radius) -> tuple[jax.Array, jax.Array]:
    """Sphere of ``radius`` (m) centred at the origin. At the centre the normal is +z."""
    d = _safe_norm(p) - radius
    n = _safe_unit(p, jnp.array([0.0, 0.0, 1.0], p.dtype))
    return d, n


def sdf_capsule(p: jax.Array, radius, half_length) -> tuple[jax.Array, jax.Array]:
    """Capsule along z: segment z in [-half_length, half_length], swept by ``radius`` (m).

    On the axis the normal is +x.
    """
    zc = jnp.clip(p[..., 2], -half_length, half_length)
    v = p - jnp.stack([jnp.zeros_like(zc), jnp.zeros_like(zc), zc], axis=-1)
    d = _safe_norm(v) - radius
    n = _safe_unit(v, jnp.array([1.0, 0.0, 0.0], p.dtype))
    return d, n


def sdf_box(p: jax.Array, half_extents) -> tuple[jax.Array, jax.Array]:
    """Axis-aligned box with ``half_extents`` (3,) (m), centred at the origin.

    Outside: Euclidean distance to the box; inside: minus the distance to the nearest face, whose
    outward normal is returned (ties broken towards the lower axis index, +side at p_i = 0).
    """
    h = jnp.asarray(half_extents, p.dtype)
    s = _sign(p)
    q = jnp.abs(p) - h  # (..., 3)
    out = jnp.maximum(q, 0.0)
    out_d = _safe_norm(out)
    qmax = jnp.max(q, axis=-1)
    d = out_d + jnp.minimum(qmax, 0.0)
    face = jax.nn.one_hot(jnp.argmax(q, axis=-1), 3, dtype=p.dtype) * s  # nearest face, inside
    n_out = s * out / jnp.where(out_d > 0.0, out_d, 1.0)[..., None]
    n = jnp.where((out_d > 0.0)[..., None], n_out, face)
    return d, n


def sdf_cylinder(p: jax.Array, radius, half_height) -> tuple[jax.Array, jax.Array]:
    """Solid cylinder along z: radius ``radius``, z in [-half_height, half_height] (m).

    On the axis the radial direction is taken as +x.
    """
    xy = p[..., :2]
    rho = _safe_norm(xy)
    u = _safe_unit(xy, jnp.array([1.0, 0.0], p.dtype))  # radial unit (..., 2)
    sz = _sign(p[..., 2])
    q = jnp.stack([rho - radius, jnp.abs(p[..., 2]) - half_height], axis=-1)  # (..., 2)
    out = jnp.maximum(q, 0.0)
    out_d = _safe_norm(out)
    d = out_d + jnp.minimum(jnp.max(q, axis=-1), 0.0)
    # outside: the gradient mixes the radial and axial directions by the outside components
    w = out / jnp.where(out_d > 0.0, out_d, 1.0)[..., None]
    n_out = jnp.concatenate([w[..., :1] * u, (w[..., 1] * sz)[..., None]], axis=-1)
    side = q[..., 0] >= q[..., 1]
    n_in = jnp.where(
        side[..., None],
        jnp.concatenate([u, jnp.zeros_like(sz)[..., None]], axis=-1),
        jnp.concatenate([jnp.zeros_like(u), sz[..., None]], axis=-1),
    )
    n = jnp.where((out_d > 0.0)[..., None], n_out, n_in)
    return d, n


def sdf_plane(p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Half-space z <= 0 (a MuJoCo plane geom, infinite): distance = z, normal = +z."""
    d = p[..., 2]
    n = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], p.dtype), p.shape)
    return d, n


# ---------------------------------------------------------------------------------------------
# objects


def quat_to_mat(quat: jax.Array) -> jax.Array:
    """MuJoCo quaternion (w, x, y, z), any norm > 0, to a rotation matrix (..., 3, 3)."""
    q = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


@struct.dataclass
class Primitive:
    """One part of an object.

    Attributes:
      kind: one of ``KINDS`` (static).
      size: (3,) MJCF-style sizes in metres; only the first ``arity`` entries are used:
        sphere (radius,), capsule (radius, half-length), cylinder (radius, half-height),
        box (half-x, half-y, half-z), plane ().
      pos: (3,) position of the part's frame in the object body's frame (m).
      quat: (4,) orientation (w, x, y, z) of the part's frame in the body frame.
    """

    kind: str = struct.field(pytree_node=False)
    size: jax.Array
    pos: jax.Array
    quat: jax.Array


@struct.dataclass
class Shape:
    """An object as a union of primitive parts, in its body frame.

    ``body_id``/``root_id`` (static, -1 if unknown) name the MuJoCo body that carries it and that
    body's kinematic-tree root (``body_rootid``), used to read its pose and velocity from
    ``xpos``/``xmat``/``cvel``. The sizes and poses are arrays, so a batch of randomised objects of the
    same structure can be vmapped over.
    """

    parts: tuple[Primitive, ...]
    body_id: int = struct.field(pytree_node=False, default=-1)
    root_id: int = struct.field(pytree_node=False, default=-1)


def make_primitive(kind: str, size, pos=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0)) -> Primitive:
    """Validated :class:`Primitive` (NumPy inputs, set-up time)."""
    if kind not in KINDS:
        raise ValueError(f"Primitive.kind must be one of {KINDS}, got {kind!r}")
    size = np.asarray(size, np.float32).reshape(-1)
    arity = _SIZE_ARITY[kind]
    if size.shape[0] < arity:
        raise ValueError(f"Primitive.size for a {kind} needs {arity} values, got {size.tolist()}")
    if np.any(~np.isfinite(size[:arity])) or np.any(size[:arity] <= 0):
        raise ValueError(f"Primitive.size of a {kind} must be finite and > 0, got {size.tolist()}")
    size = np.concatenate([size, np.zeros(3, np.float32)])[:3]
    pos = np.asarray(pos, np.float32)
    quat = np.asarray(quat, np.float32)
    if pos.shape != (3,) or not np.all(np.isfinite(pos)):
        raise ValueError(f"Primitive.pos must be 3 finite numbers, got {pos.tolist()}")
    if quat.shape != (4,) or not np.all(np.isfinite(quat)) or np.linalg.norm(quat) < 1e-6:
        raise ValueError(f"Primitive.quat must be a non-zero finite (w, x, y, z), got {quat.tolist()}")
    return Primitive(kind=kind, size=size, pos=pos, quat=quat / np.linalg.norm(quat))


def union_of_boxes(half_extents, poses=None) -> Shape:
    """A union of boxes (e.g. the cross object: two boxes).

    Args:
      half_extents: (B, 3) half sizes in metres.
      poses: optional sequence of B ``(pos (3,), quat (4,))`` in the object frame; identity if None.
    """
    half_extents = np.asarray(half_extents, np.float32)
    if half_extents.ndim != 2 or half_extents.shape[1] != 3 or half_extents.shape[0] < 1:
        raise ValueError(f"union_of_boxes: half_extents must be (B, 3), got shape {half_extents.shape}")
    if poses is None:
        poses = [((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))] * half_extents.shape[0]
    if len(poses) != half_extents.shape[0]:
        raise ValueError(f"union_of_boxes: {len(poses)} poses for {half_extents.shape[0]} boxes")
    return Shape(parts=tuple(make_primitive("box", h, p, q) for h, (p, q) in zip(half_extents, poses)))


def primitive_sdf(p_local: jax.Array, part: Primitive) -> tuple[jax.Array, jax.Array]:
    """SDF of one part at points given in the object body frame: (distance (...,), normal (...,3))."""
    rot = quat_to_mat(jnp.asarray(part.quat, p_local.dtype))  # part -> body
    q = precise.matmul(p_local - jnp.asarray(part.pos, p_local.dtype), rot)  # = rot^T (p - pos)
    size = jnp.asarray(part.size, p_local.dtype)
    if part.kind == "sphere":
        d, n = sdf_sphere(q, size[0])
    elif part.kind == "capsule":
        d, n = sdf_capsule(q, size[0], size[1])
    elif part.kind == "cylinder":
        d, n = sdf_cylinder(q, size[0], size[1])
    elif part.kind == "box":
        d, n = sdf_box(q, size)
    elif part.kind == "plane":
        d, n = sdf_plane(q)
    else:
        raise ValueError(f"Primitive.kind must be one of {KINDS}, got {part.kind!r}")
    return d, precise.matmul(n, rot.T)  # normal back to body frame


def shape_sdf(p_local: jax.Array, shape: Shape) -> tuple[jax.Array, jax.Array]:
    """SDF of a union at body-frame points (...,3): min over parts, normal of the argmin part.

    The loop over parts is a Python loop over a handful of static parts, not over points.
    """
    if not shape.parts:
        raise ValueError("Shape.parts is empty: an object needs at least one primitive")
    d, n = primitive_sdf(p_local, shape.parts[0])
    for part in shape.parts[1:]:
        d2, n2 = primitive_sdf(p_local, part)
        closer = d2 < d
        d = jnp.where(closer, d2, d)
        n = jnp.where(closer[..., None], n2, n)
    return d, n


def object_sdf(
    points_world: jax.Array, obj_pos: jax.Array, obj_mat: jax.Array, shape: Shape
) -> tuple[jax.Array, jax.Array]:
    """SDF of an object at world-frame points.

    Args:
      points_world: (..., 3) query points (m).
      obj_pos: (3,) body origin in the world (MuJoCo ``xpos[body]``).
      obj_mat: (3, 3) body orientation, body -> world (``xmat[body]`` reshaped to 3x3).
      shape: the object's :class:`Shape` in its body frame.

    Returns:
      distance (...,) in metres, negative inside; outward unit normal (..., 3) in the world frame.
    """
    points_world = jnp.asarray(points_world)
    if points_world.shape[-1:] != (3,):
        raise ValueError(f"object_sdf: points_world must be (..., 3), got {points_world.shape}")
    obj_mat = jnp.reshape(obj_mat, (3, 3))
    p_local = precise.matmul(points_world - obj_pos, obj_mat)  # = R^T (p - x)
    d, n_local = shape_sdf(p_local, shape)
    return d, precise.matmul(n_local, obj_mat.T)


def shape_from_mujoco_geoms(mj_model: mujoco.MjModel, body_name: str, *, collision_only: bool = True) -> Shape:
    """Read an object's collision geoms from an ``MjModel`` (NumPy, set-up time).

    Args:
      mj_model: the compiled model.
      body_name: the object body; all its geoms (not those of child bodies) form the union.
      collision_only: skip geoms with ``contype == conaffinity == 0`` (visual only).

    Returns:
      a :class:`Shape` with ``body_id`` and ``root_id`` filled in.

    Raises:
      ValueError: unknown body, no usable geom, or a geom type other than sphere, capsule,
        cylinder, box, plane (e.g. a mesh: no exact SDF here).
    """
    body_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    if body_id < 0:
        raise ValueError(f"shape_from_mujoco_geoms: no body named {body_name!r} in the model")
    parts = []
    for g in np.nonzero(mj_model.geom_bodyid == body_id)[0]:
        if collision_only and mj_model.geom_contype[g] == 0 and mj_model.geom_conaffinity[g] == 0:
            continue
        gtype = int(mj_model.geom_type[g])
        if gtype not in _MJ_KIND:
            name = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_GEOM, g)
            raise ValueError(
                f"shape_from_mujoco_geoms: geom {g} ({name!r}) of body {body_name!r} has "
                f"type {mujoco.mjtGeom(gtype).name}; supported: {KINDS}"
            )
        kind = _MJ_KIND[gtype]
        size = mj_model.geom_size[g] if kind != "plane" else np.ones(3)
        parts.append(make_primitive(kind, size, mj_model.geom_pos[g], mj_model.geom_quat[g]))
    if not parts:
        raise ValueError(f"shape_from_mujoco_geoms: body {body_name!r} has no collision geoms")
    return Shape(parts=tuple(parts), body_id=int(body_id), root_id=int(mj_model.body_rootid[body_id]))
