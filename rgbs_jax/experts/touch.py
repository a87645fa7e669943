"""What the experts read from touch: contact points from the 44 tactile readings and the joint angles.

Only the policy's own inputs go in (the tactile node readings and the measured joint angles, never
the object's pose): a node reading above `threshold` newtons is a contact, placed at the node's
world position by forward kinematics of the joint angles (`kinematics.tactile_node_positions`).
Nodes are grouped by what they belong to: the three fingers (index, middle, ring: taxels and FSRs),
the thumb (taxels and FSRs) and the palm FSRs.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.robot import constants as rc
from rgbs_jax.kinematics import tactile_node_positions


def _group(prefixes) -> np.ndarray:
    return np.array([any(n.startswith(p) for p in prefixes) for n in rc.TACTILE_NODE_NAMES])


FINGER_NODES = _group(("index_", "middle_", "ring_"))  # (44,) bool
THUMB_NODES = _group(("thumb_",))
PALM_NODES = _group(("palm_",))
INDEX_NODES = _group(("index_",))
RING_NODES = _group(("ring_",))


@struct.dataclass
class Touch:
    """Contacts of one step, summarised per group (all (3,) points are world frame, m).

    Attributes:
      any, fingers, thumb, palm: () bool whether any node of the group is in contact.
      finger_point, thumb_point, all_point: (3,) force-weighted mean position of the group's
        contact nodes (zeros where the group has none).
      index_force, ring_force: () summed reading of the index / ring nodes (N).
      finger_low, finger_high: (3,) per-axis minimum / maximum of the finger contact nodes'
        positions (zeros where no finger touches): the extent of the finger contact.
      touching: (4,) bool whether each of index, middle, ring, thumb (any of its nodes) touches.
    """

    any: jnp.ndarray
    fingers: jnp.ndarray
    thumb: jnp.ndarray
    palm: jnp.ndarray
    finger_point: jnp.ndarray
    thumb_point: jnp.ndarray
    all_point: jnp.ndarray
    index_force: jnp.ndarray
    ring_force: jnp.ndarray
    finger_low: jnp.ndarray
    finger_high: jnp.ndarray
    touching: jnp.ndarray


def read_touch(chain, q, readings, threshold: float = 0.05) -> Touch:
    """`Touch` from the measured joint angles q (22,) [rad] and the node readings (44,) [N]."""
    readings = jnp.asarray(readings, jnp.float32)
    if readings.shape != (rc.NUM_TACTILE_NODES,):
        raise ValueError(f"readings must have shape ({rc.NUM_TACTILE_NODES},), got {readings.shape}")
    pos = tactile_node_positions(chain, jnp.asarray(q, jnp.float32)[: rc.NUM_JOINTS])
    w = jnp.where(readings > threshold, readings, 0.0)

    def centroid(mask):
        wm = w * jnp.asarray(mask, jnp.float32)
        total = wm.sum()
        return total > 0, (wm @ pos) / jnp.maximum(total, 1e-9)

    fingers, finger_point = centroid(FINGER_NODES)
    thumb, thumb_point = centroid(THUMB_NODES)
    palm, _ = centroid(PALM_NODES)
    anyc, all_point = centroid(np.ones(rc.NUM_TACTILE_NODES, bool))
    on = (w > 0) & jnp.asarray(FINGER_NODES)
    low = jnp.where(fingers, jnp.min(jnp.where(on[:, None], pos, jnp.inf), axis=0), 0.0)
    high = jnp.where(fingers, jnp.max(jnp.where(on[:, None], pos, -jnp.inf), axis=0), 0.0)
    touching = jnp.stack([jnp.any((w > 0) & jnp.asarray(_group((f + "_",)))) for f in rc.TIP_NAMES])
    return Touch(
        any=anyc,
        fingers=fingers,
        thumb=thumb,
        palm=palm,
        finger_point=finger_point,
        thumb_point=thumb_point,
        all_point=all_point,
        index_force=(w * INDEX_NODES).sum(),
        ring_force=(w * RING_NODES).sum(),
        finger_low=low,
        finger_high=high,
        touching=touching,
    )


def grasp_features(chain, q, hand_cmd, readings, palm, threshold: float = 0.05) -> jnp.ndarray:
    """(NUM_GRASP_FEATURES,) what a closed grasp tells about where the object is, relative to the
    palm: a bias term, each digit's summed reading (N, index/middle/ring/thumb, taxels then FSRs),
    the palm FSRs, whether each digit touches, how far each digit's joints stopped short of their
    command (q - hand_cmd, rad: a finger blocked by the object stops early) and the force-weighted
    contact centroids of the fingers and the thumb relative to the palm (x, y; m).

    Args:
      chain: the robot's `KinematicChain`; q: (22,) measured joint angles [rad]; hand_cmd: (16,)
        commanded hand joints [rad]; readings: (44,) tactile readings [N]; palm: (3,) the palm's
        world position (FK of q).
    """
    t = read_touch(chain, q, readings, threshold)
    r = jnp.where(jnp.asarray(readings, jnp.float32) > threshold, readings, 0.0)
    taxels = r[:32].reshape(4, 8).sum(1)
    fsr = r[32:]
    digit_fsr = fsr[:8].reshape(4, 2).sum(1)
    lag = jnp.asarray(q, jnp.float32)[rc.NUM_ARM_JOINTS : rc.NUM_JOINTS] - hand_cmd
    rel_f = jnp.where(t.fingers, t.finger_point - palm, 0.0)[:2]
    rel_t = jnp.where(t.thumb, t.thumb_point - palm, 0.0)[:2]
    return jnp.concatenate(
        [
            jnp.ones(1),
            taxels,
            digit_fsr,
            fsr[8:].sum(keepdims=True),
            t.touching.astype(jnp.float32),
            lag,
            10.0 * rel_f,
            10.0 * rel_t,
        ]
    )


NUM_GRASP_FEATURES = 1 + 4 + 4 + 1 + 4 + 16 + 2 + 2
TOUCHING_FEATURES = slice(10, 14)  # which digits touch, in `grasp_features`
