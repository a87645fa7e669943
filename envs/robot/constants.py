"""Names and orders that are part of the public interface of the robot model.

The 22 joints (and the 22 actuators, and the proprioception / action vectors) are ordered as
`JOINT_NAMES`: 6 arm joints, then the hand: index, middle, ring as [mcp, rot, pip, dip] and the
thumb as [cmc, axl, mcp, ipl]. The 44 tactile nodes are ordered as `TACTILE_NODE_NAMES`: 32
fingertip taxels (index, middle, ring, thumb; 8 each), then 12 FSRs.
"""

from __future__ import annotations

import pathlib

XML_DIR = pathlib.Path(__file__).resolve().parent.parent / "xml"
ROBOT_XML = XML_DIR / "xarm6_leap.xml"

ARM_JOINT_NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")
FINGER_NAMES = ("index", "middle", "ring")
FINGER_JOINTS = ("mcp", "rot", "pip", "dip")
THUMB_JOINTS = ("cmc", "axl", "mcp", "ipl")
HAND_JOINT_NAMES = tuple(f"{f}_{j}" for f in FINGER_NAMES for j in FINGER_JOINTS) + tuple(
    f"thumb_{j}" for j in THUMB_JOINTS
)
JOINT_NAMES = ARM_JOINT_NAMES + HAND_JOINT_NAMES  # (22,)
ACTUATOR_NAMES = tuple(f"act_{j}" for j in JOINT_NAMES)
NUM_JOINTS = len(JOINT_NAMES)
NUM_ARM_JOINTS = len(ARM_JOINT_NAMES)
NUM_HAND_JOINTS = len(HAND_JOINT_NAMES)

TIP_NAMES = ("index", "middle", "ring", "thumb")
TAXELS_PER_TIP = 8
TAXEL_NAMES = tuple(f"{f}_tip_{k}" for f in TIP_NAMES for k in range(TAXELS_PER_TIP))  # (32,)
FSR_NAMES = (
    "index_proximal_fsr",
    "index_middle_fsr",
    "middle_proximal_fsr",
    "middle_middle_fsr",
    "ring_proximal_fsr",
    "ring_middle_fsr",
    "thumb_proximal_fsr",
    "thumb_middle_fsr",
    "palm_fsr_0",
    "palm_fsr_1",
    "palm_fsr_2",
    "palm_fsr_3",
)  # (12,)
TACTILE_NODE_NAMES = TAXEL_NAMES + FSR_NAMES  # (44,)
NUM_TACTILE_NODES = len(TACTILE_NODE_NAMES)

# Links whose surfaces carry the dense tactile sample points (every hand link with a collision geom).
HAND_BODY_NAMES = (
    ("palm",)
    + tuple(f"{f}_{s}" for f in FINGER_NAMES for s in ("proximal", "middle", "distal"))
    + ("thumb_cmc_link", "thumb_proximal", "thumb_middle", "thumb_distal")
)

CAMERA_NAMES = ("front", "side")
IMAGE_SIZE = 224  # the paper's camera images (px, square): the default of the env, data and encoder
CONTROL_HZ = 20.0  # policy / action rate (Hz): one dataset frame and one env step per period
# Site at the palm centre (on the palm face), used by IK.
PALM_SITE = "palm_center"
FINGERTIP_SITES = tuple(f"{f}_tip" for f in TIP_NAMES)

# Arm pose with the palm 30 cm above the table, fingers pointing down, palm facing +x (radians).
ARM_HOME = (0.0, -0.286, -0.8088, 0.0, 1.0949, 0.0)
HAND_HOME = (0.0,) * NUM_HAND_JOINTS
