"""Real-robot runtime: loads an exported policy artifact and maps robot readings to actions.

Depends on jax and numpy only (no flax, training code, simulator or MuJoCo):

    from rgbs_jax import runtime
    policy = runtime.load("policy.rgbs", "calibration.json", arm_unit="deg")
    chunk = policy.act({"images": {...}, "arm": ..., "hand": ..., "tactile": ...})
"""

from rgbs_jax.runtime.artifact import SCHEMA_VERSION, ArtifactError, read_artifact
from rgbs_jax.runtime.calibration import (
    CalibrationError,
    CameraCalibration,
    calibration_dict,
    load_calibration,
    parse_calibration,
)
from rgbs_jax.runtime.conventions import leap_from_sim, leap_to_sim, robot_to_sim, sim_to_robot
from rgbs_jax.runtime.images import area_weights, preprocess_image
from rgbs_jax.runtime.policy import (
    Action,
    ActionChunk,
    ActionQueue,
    NonFiniteActionError,
    ObservationHistory,
    RuntimePolicy,
    load,
)

__all__ = [
    "Action",
    "ActionChunk",
    "ActionQueue",
    "ArtifactError",
    "CalibrationError",
    "CameraCalibration",
    "NonFiniteActionError",
    "ObservationHistory",
    "RuntimePolicy",
    "SCHEMA_VERSION",
    "area_weights",
    "calibration_dict",
    "leap_from_sim",
    "leap_to_sim",
    "load",
    "load_calibration",
    "parse_calibration",
    "preprocess_image",
    "read_artifact",
    "robot_to_sim",
    "sim_to_robot",
]
