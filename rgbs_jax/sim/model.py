"""Loading a task's MuJoCo model and reading what the rest of the program needs from it."""

from __future__ import annotations

import copy
import functools

import mujoco
import numpy as np

from envs.robot import constants as rc
from envs.tasks import TaskSpec


@functools.cache
def _load(xml_path: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(xml_path)


def load_model(task: TaskSpec) -> mujoco.MjModel:
    """The task's `MjModel` (a fresh copy: callers may edit options without affecting others)."""
    mj_model = copy.copy(_load(str(task.xml)))
    check_robot_layout(mj_model)
    return mj_model


def check_robot_layout(mj_model: mujoco.MjModel) -> None:
    """Refuses a model whose joints, actuators, tactile sites or cameras are not the public order."""
    names = [mj_model.joint(i).name for i in range(rc.NUM_JOINTS)]
    if tuple(names) != rc.JOINT_NAMES:
        raise ValueError(f"model joints 0..21 are {names}, expected {list(rc.JOINT_NAMES)}")
    acts = [mj_model.actuator(i).name for i in range(mj_model.nu)]
    if tuple(acts) != rc.ACTUATOR_NAMES:
        raise ValueError(f"model actuators are {acts}, expected {list(rc.ACTUATOR_NAMES)}")
    for i, name in enumerate(rc.JOINT_NAMES):
        if mj_model.jnt_qposadr[i] != i or mj_model.jnt_dofadr[i] != i:
            raise ValueError(f"joint {name!r} must have qpos/dof address {i}")
    for name in rc.TACTILE_NODE_NAMES:
        if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, name) < 0:
            raise ValueError(f"model lacks the tactile node site {name!r}")
    cams = [mj_model.camera(i).name for i in range(mj_model.ncam)]
    if tuple(cams) != rc.CAMERA_NAMES:
        raise ValueError(f"model cameras are {cams}, expected {list(rc.CAMERA_NAMES)}")


def tactile_site_ids(mj_model: mujoco.MjModel) -> np.ndarray:
    """(44,) site ids of the tactile nodes in the public order."""
    return np.array([mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, n) for n in rc.TACTILE_NODE_NAMES], np.int32)


def home_qpos(mj_model: mujoco.MjModel) -> np.ndarray:
    """(nq,) the model's qpos0 with the robot at its home pose."""
    qpos = mj_model.qpos0.copy()
    qpos[: rc.NUM_ARM_JOINTS] = rc.ARM_HOME
    qpos[rc.NUM_ARM_JOINTS : rc.NUM_JOINTS] = rc.HAND_HOME
    return qpos


def joint_ranges(mj_model: mujoco.MjModel) -> np.ndarray:
    """(22, 2) joint limits (rad) in the public joint order."""
    return np.asarray(mj_model.jnt_range[: rc.NUM_JOINTS], np.float32)
