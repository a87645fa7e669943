"""Touch in the env: tactile simulation on MJX state and its saliency maps, once per control step.

`TouchModel` holds what is fixed for a task (the hand's surface sample points and their tactile
nodes, the object's SDF shape, the tactile and saliency settings) and is called by the env with a
world's MJX `Data`:

  MJX Data --FK--> hand sample points --SDF vs object--> DenseContacts --> 44 node readings
  DenseContacts (positions, |F|, active) --project (K, R, t)--> saliency (2, H, W)
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from envs.robot import constants as rc
from rgbs_jax.saliency.camera import CameraParams
from rgbs_jax.saliency.config import SaliencyConfig
from rgbs_jax.saliency.contacts import saliency_from_contacts
from rgbs_jax.tactile import contact as contact_lib
from rgbs_jax.tactile import sample_points as sp
from rgbs_jax.tactile import sdf as sdf_lib


@dataclasses.dataclass(frozen=True)
class SampleConfig:
    """Dense hand-surface sampling.

    Attributes:
      spacing: target spacing of the sample points (m) on the hand links.
      tip_spacing: spacing on the distal phalanges (fingertip pads are sampled more densely).
      max_points: cap on the number of points (spacings grow together to fit).
    """

    spacing: float = 0.010
    tip_spacing: float = 0.006
    max_points: int = 512

    def __post_init__(self):
        for name in ("spacing", "tip_spacing"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.001 <= v <= 0.05):
                raise ValueError(f"SampleConfig.{name} must be in [0.001, 0.05] m, got {v!r}")
        if not (isinstance(self.max_points, int) and self.max_points >= 16):
            raise ValueError(f"SampleConfig.max_points must be an int >= 16, got {self.max_points!r}")


def build_hand_samples(mj_model, config: SampleConfig = SampleConfig()) -> sp.SurfaceSamples:
    """Sample points on every hand link, each assigned to the nearest tactile node on that link
    that faces the same side (so the backs of the fingertips do not count for the pad taxels)."""
    nodes = sp.tactile_node_sites(mj_model, rc.TACTILE_NODE_NAMES)
    tips = {f"{f}_distal": config.tip_spacing for f in rc.TIP_NAMES}
    return sp.build_surface_samples(
        mj_model,
        rc.HAND_BODY_NAMES,
        spacing=config.spacing,
        body_spacing=tips,
        max_points=config.max_points,
        nodes=nodes,
        min_normal_dot=0.0,
    )


class TouchModel:
    """Per-step tactile readings, dense contacts and saliency for one task's env.

    Args:
      env: the `Env` (its model, task and image size).
      tactile_config: `rgbs_jax.tactile.TactileConfig` (None: defaults).
      saliency_config: `SaliencyConfig` (None: the paper's simulation defaults).
      sample_config: `SampleConfig` (None: defaults).
    """

    def __init__(self, env, *, tactile_config=None, saliency_config=None, sample_config=None):
        self.tactile_config = tactile_config or contact_lib.TactileConfig()
        self.saliency_config = saliency_config or SaliencyConfig()
        self.sample_config = sample_config or SampleConfig()
        if self.tactile_config.num_nodes != rc.NUM_TACTILE_NODES:
            raise ValueError(
                f"TactileConfig.num_nodes must be {rc.NUM_TACTILE_NODES} for this robot, "
                f"got {self.tactile_config.num_nodes}"
            )
        self.samples = build_hand_samples(env.mj_model, self.sample_config)
        self.shape = sdf_lib.shape_from_mujoco_geoms(env.mj_model, env.task.object_body)
        self.image_size = env.image_size
        self.num_points = self.samples.num_points

    def contacts(self, data) -> tuple[contact_lib.DenseContacts, jax.Array]:
        """(DenseContacts over the P sample points, (44,) node readings in N) of one world."""
        return contact_lib.simulate_tactile_from_data(self.samples, self.shape, data, self.tactile_config)

    def __call__(self, data, cameras: CameraParams):
        """(DenseContacts, (44,) readings, (C, H, W) saliency) of one world's MJX data; point
        velocities come from MJX's `cvel` (no finite differences, so no previous state)."""
        contacts, readings = self.contacts(data)
        saliency = saliency_from_contacts(
            contacts.positions,
            contacts.magnitudes,
            cameras,
            self.saliency_config,
            image_size=self.image_size,
            active=contacts.active,
        )
        return contacts, readings, saliency


def node_sites_local(mj_model) -> tuple[np.ndarray, np.ndarray]:
    """(44,) body ids and (44, 3) local offsets (m) of the tactile nodes, in the public order."""
    nodes = sp.tactile_node_sites(mj_model, rc.TACTILE_NODE_NAMES)
    return np.asarray(nodes.body_id), np.asarray(nodes.local_pos, np.float32)
