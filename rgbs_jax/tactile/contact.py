"""Contact band, spring-damper normal force with regularised Coulomb friction, node readings.

Contact model (per hand sample point, against the nearest object):

* ``dist`` is the object's signed distance at the point (m, negative inside) and ``n`` its outward
  normal there, which points from the object towards the hand.
* The point is **active** when ``dist < band``. Penetration is measured relative to the band:
  ``delta = band - dist`` (> 0 for active points). So a finger resting on the object, which in
  MuJoCo sits from a fraction of a mm outside (margins) to a few mm inside (soft constraints,
  depending on ``solref``), reads a non-zero force, and a deeper press reads more.
* Normal force (N) ``F_n = max(0, k * delta + c * delta_rate)`` with
  ``delta_rate = -(v_hand - v_obj) . n`` (approach speed); the clip makes it never pull (a fast
  separation cannot produce adhesion). Inactive points have ``F_n = 0``.
* Friction on the hand opposes the hand point's slip relative to the object material point there:
  ``v_t = v_rel - (v_rel . n) n``, ``F_t = -mu F_n v_t / sqrt(|v_t|^2 + eps^2)``. Smooth, defined
  (zero) at zero slip and ``|F_t| < mu F_n`` always (-> ``mu F_n`` for ``|v_t| >> eps``).
* The force **on the hand** is ``F = F_n n + F_t``; its magnitude ``|F| = sqrt(F_n^2 + |F_t|^2)``.

Node readings: each tactile node sums the force magnitudes (``reading="total"``) or normal forces
(``reading="normal"``) of the points in its region (``SurfaceSamples.node_index``), then saturates
at the node's limit: ``min(f, limit)`` (``saturation="clip"``, like a real sensor's range) or
``limit * tanh(f / limit)`` (``"smooth"``, differentiable everywhere).

Default magnitudes. A 100 g cube weighs 0.98 N; held by 4 fingertips with mu = 0.5 it needs a total
normal force of at least 2 N, ~4-8 N with a usual safety margin: 1-2 N per fingertip. A fingertip
pad (radius ~1 cm) on a flat face with a 2 mm band has the points within ~6-8 mm of the touch point
active, ~5 points at the ~8 mm fingertip spacing the env uses, with a mean ``delta`` of ~1.5 mm.
With ``k = 150`` N/m that is ~1 N per fingertip at a 1 mm press. Measured on the project robot
(``tests/tactile/test_robot_tactile.py``; fingertip pressed into the cube face, at rest): 0.7, 1.1,
2.0, 4.8 N at 0.5, 1, 2, 4 mm. MuJoCo's contacts with the robot's ``solref="0.01 1"`` penetrate
little (~0.1 mm for a cube resting under its weight), so in simulation the readings are dominated
by the band and the contact area, and grow with the squeeze through the penetration. The
damping ``c = 3`` N s/m (time constant ``c/k = 20`` ms, one control step) adds 0.3 N per point at
0.1 m/s approach. Readings scale with the density of points: retune ``stiffness`` with the spacing.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.robot import constants as rc
from rgbs_jax import precise
from rgbs_jax.tactile import sample_points as sp
from rgbs_jax.tactile import sdf as sdf_lib


@dataclasses.dataclass(frozen=True)
class TactileConfig:
    """Static tactile-simulation parameters (hashable; keep it out of traced pytrees).

    Attributes:
      stiffness: per-point spring constant k (N/m).
      damping: per-point damper c (N s/m).
      friction: Coulomb coefficient mu (>= 0, dimensionless).
      band: contact band width (m); points with signed distance < band are active.
      slip_velocity: friction regularisation eps (m/s).
      node_limit: saturation of each node reading (N): a scalar or one value per node.
      num_nodes: number of tactile nodes (paper: 44 = 32 fingertip taxels + 12 FSR).
      reading: "total" (sum of |F|) or "normal" (sum of F_n) per node.
      saturation: "clip" or "smooth" (see module docstring).
    """

    stiffness: float = 150.0
    damping: float = 3.0
    friction: float = 0.5
    band: float = 0.002
    slip_velocity: float = 0.005
    node_limit: float | tuple[float, ...] = 10.0
    num_nodes: int = rc.NUM_TACTILE_NODES
    reading: str = "total"
    saturation: str = "clip"

    def __post_init__(self):
        for name, strict in (
            ("stiffness", True),
            ("band", True),
            ("slip_velocity", True),
            ("damping", False),
            ("friction", False),
        ):
            value = getattr(self, name)
            ok = _is_real(value) and math.isfinite(value) and (value > 0 if strict else value >= 0)
            if not ok:
                raise ValueError(
                    f"TactileConfig.{name} must be a finite number {'>' if strict else '>='} 0, got {value!r}"
                )
            object.__setattr__(self, name, float(value))
        if isinstance(self.num_nodes, bool) or not (
            isinstance(self.num_nodes, numbers.Integral) and self.num_nodes >= 1
        ):
            raise ValueError(f"TactileConfig.num_nodes must be an int >= 1, got {self.num_nodes!r}")
        object.__setattr__(self, "num_nodes", int(self.num_nodes))
        limit = self.node_limit
        scalar = not isinstance(limit, (list, tuple)) and np.ndim(limit) == 0
        if not scalar:
            values = tuple(limit) if isinstance(limit, (list, tuple)) else tuple(np.asarray(limit).reshape(-1).tolist())
            if len(values) != self.num_nodes:
                raise ValueError(
                    f"TactileConfig.node_limit has {len(values)} values, expected num_nodes={self.num_nodes}"
                )
        else:
            values = (limit,)
        for v in values:
            if not (_is_real(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"TactileConfig.node_limit values must be finite and > 0 N, got {v!r}")
        values = tuple(float(v) for v in values)
        object.__setattr__(self, "node_limit", values[0] if scalar else values)
        if self.reading not in ("total", "normal"):
            raise ValueError(f"TactileConfig.reading must be 'total' or 'normal', got {self.reading!r}")
        if self.saturation not in ("clip", "smooth"):
            raise ValueError(f"TactileConfig.saturation must be 'clip' or 'smooth', got {self.saturation!r}")


def _is_real(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


@struct.dataclass
class DenseContacts:
    """Per-sample-point contacts, fixed shape (inactive points: zero force).

    Attributes:
      positions: (P, 3) world positions of the hand sample points (m).
      forces: (P, 3) force on the hand (N): ``F_n * normal + F_t``.
      magnitudes: (P,) |forces| (N).
      normal_force: (P,) F_n >= 0 (N).
      normals: (P, 3) object outward normal at the point (object -> hand, unit).
      distance: (P,) signed distance to the object (m).
      active: (P,) bool, distance < band.
    """

    positions: jax.Array
    forces: jax.Array
    magnitudes: jax.Array
    normal_force: jax.Array
    normals: jax.Array
    distance: jax.Array
    active: jax.Array


def compute_contacts(
    points: jax.Array,
    point_vel: jax.Array,
    sdf_dist: jax.Array,
    sdf_normal: jax.Array,
    obj_point_vel: jax.Array,
    cfg: TactileConfig,
) -> DenseContacts:
    """Dense spring-damper + friction contacts (see the module docstring for the model).

    Args:
      points: (P, 3) hand points, world (m). point_vel: (P, 3) their velocities (m/s).
      sdf_dist: (P,) object signed distance at the points (m). sdf_normal: (P, 3) object outward
        unit normal. obj_point_vel: (P, 3) velocity of the object's material at the points (m/s).
      cfg: the config.
    """
    p = points.shape[0]
    for name, x, shape in (
        ("points", points, (p, 3)),
        ("point_vel", point_vel, (p, 3)),
        ("sdf_dist", sdf_dist, (p,)),
        ("sdf_normal", sdf_normal, (p, 3)),
        ("obj_point_vel", obj_point_vel, (p, 3)),
    ):
        if tuple(x.shape) != shape:
            raise ValueError(f"compute_contacts: {name} must have shape {shape}, got {tuple(x.shape)}")
    active = sdf_dist < cfg.band
    delta = jnp.where(active, cfg.band - sdf_dist, 0.0)
    v_rel = point_vel - obj_point_vel  # hand rel. object
    v_n = precise.dot_last(v_rel, sdf_normal)  # > 0: separating
    f_n = jnp.where(active, jnp.maximum(0.0, cfg.stiffness * delta - cfg.damping * v_n), 0.0)
    v_t = v_rel - v_n[:, None] * sdf_normal
    slip = jnp.sqrt(precise.dot_last(v_t, v_t) + cfg.slip_velocity**2)  # > 0 always
    f_t = -(cfg.friction * f_n / slip)[:, None] * v_t
    forces = f_n[:, None] * sdf_normal + f_t
    # |F| = F_n sqrt(1 + (mu |v_t| / slip)^2) since F_t is orthogonal to n; written so that it
    # stays differentiable at F = 0
    tan_ratio_sq = cfg.friction**2 * precise.dot_last(v_t, v_t) / slip**2
    mag = f_n * jnp.sqrt(1.0 + tan_ratio_sq)
    return DenseContacts(
        positions=points,
        forces=forces,
        magnitudes=mag,
        normal_force=f_n,
        normals=sdf_normal,
        distance=sdf_dist,
        active=active,
    )


def node_readings(contacts: DenseContacts, node_index: jax.Array, cfg: TactileConfig) -> jax.Array:
    """One reading per tactile node (num_nodes,) in N: summed region force, saturated at the limit.

    Args:
      contacts: dense contacts of P points. node_index: (P,) int node of each point, -1 for none.
    """
    value = contacts.magnitudes if cfg.reading == "total" else contacts.normal_force
    idx = jnp.where(node_index >= 0, node_index, cfg.num_nodes)  # -1 -> dropped bin
    total = jax.ops.segment_sum(value, idx, num_segments=cfg.num_nodes + 1)[: cfg.num_nodes]
    limit = jnp.asarray(cfg.node_limit, value.dtype)
    if cfg.saturation == "clip":
        return jnp.minimum(total, limit)
    return limit * jnp.tanh(total / limit)


def _as_tuple(shapes) -> tuple[sdf_lib.Shape, ...]:
    shapes = (shapes,) if isinstance(shapes, sdf_lib.Shape) else tuple(shapes)
    if not shapes:
        raise ValueError("simulate_tactile: shapes is empty")
    for s in shapes:
        if not isinstance(s, sdf_lib.Shape):
            raise TypeError(f"simulate_tactile: shapes must be Shape objects, got {type(s).__name__}")
        if s.body_id < 0 or s.root_id < 0:
            raise ValueError(
                f"simulate_tactile: a Shape needs body_id/root_id >= 0 (use "
                f"shape_from_mujoco_geoms), got body_id={s.body_id}, root_id={s.root_id}"
            )
    return shapes


def nearest_object(
    points: jax.Array,
    shapes: sdf_lib.Shape | Sequence[sdf_lib.Shape],
    xpos: jax.Array,
    xmat: jax.Array,
    cvel: jax.Array,
    subtree_com: jax.Array,
):
    """Signed distance (P,), normal (P, 3) and object material velocity (P, 3) of the nearest object.

    With several objects (e.g. the task object and a table) each point takes the one at the smallest
    signed distance.
    """
    xmat = jnp.reshape(xmat, (-1, 3, 3))
    best = None
    for s in _as_tuple(shapes):
        d, n = sdf_lib.object_sdf(points, xpos[s.body_id], xmat[s.body_id], s)
        v = sp.point_velocity(points, s.body_id, s.root_id, cvel, subtree_com)
        if best is None:
            best = (d, n, v)
        else:
            closer = d < best[0]
            best = (
                jnp.where(closer, d, best[0]),
                jnp.where(closer[:, None], n, best[1]),
                jnp.where(closer[:, None], v, best[2]),
            )
    return best


def simulate_tactile(
    samples: sp.SurfaceSamples,
    shapes: sdf_lib.Shape | Sequence[sdf_lib.Shape],
    xpos: jax.Array,
    xmat: jax.Array,
    cvel: jax.Array,
    subtree_com: jax.Array,
    cfg: TactileConfig,
) -> tuple[DenseContacts, jax.Array]:
    """The whole tactile pipeline for one world, on MuJoCo/MJX data fields.

    Args:
      samples: hand sample points (``build_surface_samples``).
      shapes: the object (or a tuple of objects), each from ``shape_from_mujoco_geoms``.
      xpos: (nbody, 3); xmat: (nbody, 3, 3) or (nbody, 9); cvel: (nbody, 6);
        subtree_com: (nbody, 3): as in ``mujoco.MjData`` / ``mjx.Data`` after forward kinematics
        and velocities (``mj_forward`` / ``mjx.forward`` / ``mjx.step``).
      cfg: the config (static).

    Returns:
      (DenseContacts over the P points, node readings (cfg.num_nodes,) in N). Jit it with ``cfg``
      (and the shapes' static structure) closed over, and vmap it over worlds.
    """
    nbody = xpos.shape[0]
    for name, x, tail in (("xpos", xpos, (3,)), ("cvel", cvel, (6,)), ("subtree_com", subtree_com, (3,))):
        if x.ndim != 2 or tuple(x.shape[1:]) != tail or x.shape[0] != nbody:
            raise ValueError(f"simulate_tactile: {name} must be (nbody={nbody}, {tail[0]}), got {tuple(x.shape)}")
    if tuple(xmat.shape) not in ((nbody, 3, 3), (nbody, 9)):
        raise ValueError(f"simulate_tactile: xmat must be ({nbody}, 3, 3) or ({nbody}, 9), got {tuple(xmat.shape)}")
    points = sp.samples_to_world(samples, xpos, xmat)
    vel = sp.samples_velocity(samples, points, cvel, subtree_com)
    dist, normal, obj_vel = nearest_object(points, shapes, xpos, xmat, cvel, subtree_com)
    contacts = compute_contacts(points, vel, dist, normal, obj_vel, cfg)
    return contacts, node_readings(contacts, samples.node_index, cfg)


def simulate_tactile_from_data(
    samples: sp.SurfaceSamples, shapes: sdf_lib.Shape | Sequence[sdf_lib.Shape], data, cfg: TactileConfig
) -> tuple[DenseContacts, jax.Array]:
    """``simulate_tactile`` reading ``xpos``, ``xmat``, ``cvel``, ``subtree_com`` off an
    ``mjx.Data`` (or ``mujoco.MjData``, or any object with those attributes)."""
    return simulate_tactile(
        samples,
        shapes,
        jnp.asarray(data.xpos),
        jnp.asarray(data.xmat),
        jnp.asarray(data.cvel),
        jnp.asarray(data.subtree_com),
        cfg,
    )
