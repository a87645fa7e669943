"""Writes `envs/xml/xarm6_leap.xml`, the robot model, from the kinematic tables below.

The MJCF file is the data the package loads; this script is how it was made, kept so that a change
of a link length or a tactile node is one edit here followed by `python -m envs.robot.generate_xml`
(a test checks that the committed XML equals this script's output).

Arm: UFACTORY xArm6, joint origins, rolls and limits from `xarm_ros` (xarm_description/urdf/xarm6):
  joint1 xyz (0, 0, 0.267)            rpy (0, 0, 0)      limit +-2pi
  joint2 xyz (0, 0, 0)                rpy (-pi/2, 0, 0)  limit [-2.059, 2.0944]
  joint3 xyz (0.0535, -0.2845, 0)     rpy (0, 0, 0)      limit [-3.927, 0.19198]
  joint4 xyz (0.0775, 0.3425, 0)      rpy (-pi/2, 0, 0)  limit +-2pi
  joint5 xyz (0, 0, 0)                rpy (pi/2, 0, 0)   limit [-1.69297, pi]
  joint6 xyz (0.076, 0.097, 0)        rpy (-pi/2, 0, 0)  limit +-2pi
all about their local z axes; link masses from the same URDF.

Hand: a LEAP-style right hand (16 DoF) built from primitives, mounted on the flange with its
fingers along the flange axis (link6 +z) and its palm facing link6 +x. Index, middle and ring
fingers each have the joints [mcp, rot, pip, dip] in kinematic order (LEAP's MCP flexion comes
first and its abduction "rot" rotates with it); the thumb has [cmc, axl, mcp, ipl]. Joint ranges
are LEAP's (mcp -0.314..2.23, rot +-1.047, pip -0.506..1.885, dip -0.366..2.042; thumb cmc
-0.349..2.094, axl -0.47..2.443, mcp -1.20..1.90, ipl -1.34..1.88). Link lengths follow LEAP's
scale (proximal 50 mm, middle 35 mm, distal 45 mm with a round fingertip pad).

Tactile nodes (44 sites, their order is public): 4 fingertip pads (index, middle, ring, thumb) of
8 taxels each (a 4 x 2 grid on the pad, TwinTac-like), then 12 FSRs: the proximal and middle
phalanx of each finger and of the thumb (8), and 4 on the palm.
"""

from __future__ import annotations

import math
import pathlib

HERE = pathlib.Path(__file__).resolve().parent
OUT = HERE.parent / "xml" / "xarm6_leap.xml"

PI = math.pi
ROLL_M90 = "0.70710678 -0.70710678 0 0"  # rpy (-pi/2, 0, 0)
ROLL_P90 = "0.70710678 0.70710678 0 0"  # rpy (pi/2, 0, 0)

FINGER_RANGES = {"mcp": (-0.314, 2.23), "rot": (-1.047, 1.047), "pip": (-0.506, 1.885), "dip": (-0.366, 2.042)}
THUMB_RANGES = {"cmc": (-0.349, 2.094), "axl": (-0.47, 2.443), "mcp": (-1.20, 1.90), "ipl": (-1.34, 1.88)}
FINGERS = (("index", 0.036), ("middle", 0.0), ("ring", -0.036))  # (name, y of the MCP on the palm)
PROX, MID, DIST = 0.050, 0.035, 0.030  # phalanx lengths (m); the distal carries a 12 mm tip sphere
RAD = 0.0105  # phalanx capsule radius (m)
TIP_R = 0.012  # fingertip pad sphere radius (m)
MCP_Z = 0.112  # MCP height above the flange along the finger axis (m)


def _taxels(prefix: str) -> str:
    """8 taxel sites on the palmar (+x) side of a distal phalanx: 4 along the pad x 2 across."""
    rows = []
    k = 0
    for z in (0.010, 0.018, 0.026, 0.034):
        for y in (-0.0045, 0.0045):
            # On the capsule/sphere surface facing +x (the side the finger flexes towards).
            x = RAD if z < DIST else math.sqrt(max(TIP_R**2 - (z - DIST) ** 2 - y * y, 0.0))
            rows.append(f'<site name="{prefix}_tip_{k}" class="taxel" pos="{x:.4f} {y:.4f} {z:.4f}"/>')
            k += 1
    return "\n".join(rows)


def _finger(name: str, y: float) -> str:
    r = FINGER_RANGES
    return f"""
        <body name="{name}_mcp_link" pos="0 {y} {MCP_Z}">
          <joint name="{name}_mcp" axis="0 1 0" range="{r["mcp"][0]} {r["mcp"][1]}" class="hand"/>
          <inertial pos="0 0 0.004" mass="0.03" diaginertia="4e-6 4e-6 3e-6"/>
          <geom class="hand_visual" type="box" size="0.011 0.012 0.008" pos="0 0 0.002"/>
          <body name="{name}_proximal" pos="0 0 0.008">
            <joint name="{name}_rot" axis="1 0 0" range="{r["rot"][0]} {r["rot"][1]}" class="hand"/>
            <inertial pos="0 0 {PROX / 2}" mass="0.045" diaginertia="1.2e-5 1.2e-5 3e-6"/>
            <geom class="hand_col" type="capsule" fromto="0 0 0.004 0 0 {PROX - 0.004}" size="{RAD}"/>
            <site name="{name}_proximal_fsr" class="fsr" pos="{RAD:.4f} 0 {PROX / 2:.4f}"/>
            <body name="{name}_middle" pos="0 0 {PROX}">
              <joint name="{name}_pip" axis="0 1 0" range="{r["pip"][0]} {r["pip"][1]}" class="hand"/>
              <inertial pos="0 0 {MID / 2}" mass="0.03" diaginertia="5e-6 5e-6 2e-6"/>
              <geom class="hand_col" type="capsule" fromto="0 0 0.004 0 0 {MID - 0.004}" size="{RAD}"/>
              <site name="{name}_middle_fsr" class="fsr" pos="{RAD:.4f} 0 {MID / 2:.4f}"/>
              <body name="{name}_distal" pos="0 0 {MID}">
                <joint name="{name}_dip" axis="0 1 0" range="{r["dip"][0]} {r["dip"][1]}" class="hand"/>
                <inertial pos="0 0 0.02" mass="0.025" diaginertia="4e-6 4e-6 1.5e-6"/>
                <geom class="hand_col" type="capsule" fromto="0 0 0.004 0 0 {DIST}" size="{RAD}"/>
                <geom class="pad" type="sphere" pos="0 0 {DIST}" size="{TIP_R}"/>
                <site name="{name}_tip" class="marker" pos="0 0 {DIST + TIP_R}"/>
{_taxels(name)}
              </body>
            </body>
          </body>
        </body>"""


def _thumb() -> str:
    r = THUMB_RANGES
    # The thumb's CMC sits on the palm face near the wrist; its metacarpal sticks out of the palm
    # (+x) so that the flexing thumb opposes the fingers across the palm.
    return f"""
        <body name="thumb_cmc_link" pos="0.014 0.0 0.104">
          <joint name="thumb_cmc" axis="0 0 -1" range="{r["cmc"][0]} {r["cmc"][1]}" class="hand"/>
          <inertial pos="0.025 0 0" mass="0.04" diaginertia="4e-6 1e-5 1e-5"/>
          <geom class="hand_col" type="capsule" fromto="0.008 0 0 0.054 0 0" size="0.011"/>
          <body name="thumb_axl_link" pos="0.064 0 0">
            <joint name="thumb_axl" axis="1 0 0" range="{r["axl"][0]} {r["axl"][1]}" class="hand"/>
            <inertial pos="0 0 0.005" mass="0.02" diaginertia="2e-6 2e-6 2e-6"/>
            <geom class="hand_visual" type="box" size="0.011 0.011 0.008" pos="0 0 0.004"/>
            <body name="thumb_proximal" pos="0 0 0.010">
              <joint name="thumb_mcp" axis="0 -1 0" range="{r["mcp"][0]} {r["mcp"][1]}" class="hand"/>
              <inertial pos="0 0 {PROX / 2}" mass="0.045" diaginertia="1.2e-5 1.2e-5 3e-6"/>
              <geom class="hand_col" type="capsule" fromto="0 0 0.004 0 0 {PROX - 0.004}" size="{RAD}"/>
              <site name="thumb_proximal_fsr" class="fsr" pos="{-RAD:.4f} 0 {PROX / 2:.4f}"/>
              <body name="thumb_middle" pos="0 0 {PROX}">
                <joint name="thumb_ipl" axis="0 -1 0" range="{r["ipl"][0]} {r["ipl"][1]}" class="hand"/>
                <inertial pos="0 0 0.025" mass="0.035" diaginertia="6e-6 6e-6 2e-6"/>
                <geom class="hand_col" type="capsule" fromto="0 0 0.004 0 0 {MID - 0.004}" size="{RAD}"/>
                <site name="thumb_middle_fsr" class="fsr" pos="{-RAD:.4f} 0 {MID / 2:.4f}"/>
                <body name="thumb_distal" pos="0 0 {MID}">
                  <inertial pos="0 0 0.02" mass="0.02" diaginertia="3e-6 3e-6 1e-6"/>
                  <geom class="hand_col" type="capsule" fromto="0 0 0.002 0 0 {DIST}" size="{RAD}"/>
                  <geom class="pad" type="sphere" pos="0 0 {DIST}" size="{TIP_R}"/>
                  <site name="thumb_tip" class="marker" pos="0 0 {DIST + TIP_R}"/>
{_thumb_taxels()}
                </body>
              </body>
            </body>
          </body>
        </body>"""


def _thumb_taxels() -> str:
    # The thumb pad faces -x (towards the fingers): mirror of the finger pads.
    return _taxels("thumb").replace('pos="0.', 'pos="-0.')


ARM = [
    # name, body pos, body quat, range, mass, capsule fromto (in the child frame), radius
    ("joint1", "0 0 0.267", None, (-2 * PI, 2 * PI), 2.16, "0 0 -0.14 0 0 0.0", 0.055),
    ("joint2", "0 0 0", ROLL_M90, (-2.059, 2.0944), 1.71, "0 0 0 0.0535 -0.2845 0", 0.05),
    ("joint3", "0.0535 -0.2845 0", None, (-3.927, 0.19198), 1.38, "0 0 0 0.0775 0.3425 0", 0.045),
    ("joint4", "0.0775 0.3425 0", ROLL_M90, (-2 * PI, 2 * PI), 1.70, "0 0 -0.06 0 0 0.0", 0.04),
    ("joint5", "0 0 0", ROLL_P90, (-1.69297, PI), 1.23, "0 0 0 0.076 0.097 0", 0.04),
    ("joint6", "0.076 0.097 0", ROLL_M90, (-2 * PI, 2 * PI), 0.17, "0 0 -0.02 0 0 0.0", 0.038),
]


def _arm(inner: str) -> str:
    text = inner
    for i in reversed(range(6)):
        name, pos, quat, (lo, hi), mass, fromto, rad = ARM[i]
        q = f' quat="{quat}"' if quat else ""
        text = f"""<body name="link{i + 1}" pos="{pos}"{q}>
  <joint name="{name}" axis="0 0 1" range="{lo:.5f} {hi:.5f}" class="arm"/>
  <inertial pos="0 0 0" mass="{mass}" diaginertia="{0.4 * mass * rad * rad + 0.004:.5f} {0.4 * mass * rad * rad + 0.004:.5f} {0.4 * mass * rad * rad + 0.002:.5f}"/>
  <geom class="arm_col" type="capsule" fromto="{fromto}" size="{rad}"/>
{text}
</body>"""
    return text


HAND = f"""<body name="palm" pos="0 0 0">
  <inertial pos="0 0 0.06" mass="0.35" diaginertia="6e-4 5e-4 2.5e-4"/>
  <geom class="hand_visual" type="cylinder" size="0.038 0.006" pos="0 0 0.006" rgba="0.2 0.2 0.2 1"/>
  <geom class="hand_col" type="box" size="0.013 0.052 0.047" pos="0 0 0.060"/>
  <site name="palm_center" class="marker" pos="0.013 0 0.070"/>
  <site name="palm_fsr_0" class="fsr" pos="0.013 0.024 0.086"/>
  <site name="palm_fsr_1" class="fsr" pos="0.013 -0.024 0.086"/>
  <site name="palm_fsr_2" class="fsr" pos="0.013 0.024 0.040"/>
  <site name="palm_fsr_3" class="fsr" pos="0.013 -0.024 0.040"/>
  {"".join(_finger(n, y) for n, y in FINGERS)}
  {_thumb()}
</body>"""


def arm_joint_names() -> list[str]:
    return [a[0] for a in ARM]


def build() -> str:
    return f"""<!-- Generated by envs/robot/generate_xml.py: edit that script, not this file. -->
<mujoco model="xarm6_leap">
  <compiler angle="radian" autolimits="true"/>
  <default>
    <default class="arm">
      <joint damping="2.0" armature="0.2" frictionloss="0.0"/>
      <position kp="800" kv="60" forcerange="-150 150"/>
    </default>
    <default class="hand">
      <joint damping="0.05" armature="0.002"/>
      <position kp="3.0" kv="0.12" forcerange="-4 4"/>
    </default>
    <default class="arm_col">
      <geom contype="4" conaffinity="0" group="2" rgba="0.85 0.86 0.88 1" density="0"/>
    </default>
    <default class="hand_col">
      <geom contype="2" conaffinity="1" group="2" rgba="0.25 0.25 0.28 1" density="0"
            friction="1.0 0.02 0.001" solref="0.01 1" solimp="0.9 0.95 0.001"/>
    </default>
    <default class="pad">
      <geom contype="2" conaffinity="1" group="2" rgba="0.9 0.9 0.92 1" density="0"
            friction="1.2 0.02 0.001" solref="0.01 1" solimp="0.9 0.95 0.001"/>
    </default>
    <default class="hand_visual">
      <geom contype="0" conaffinity="0" group="2" rgba="0.15 0.15 0.17 1" density="0"/>
    </default>
    <default class="taxel">
      <site type="sphere" size="0.0015" group="4" rgba="1 0.3 0.1 1"/>
    </default>
    <default class="fsr">
      <site type="box" size="0.001 0.006 0.006" group="4" rgba="0.1 0.4 1 1"/>
    </default>
    <default class="marker">
      <site type="sphere" size="0.003" group="5" rgba="0 1 0 1"/>
    </default>
  </default>

  <worldbody>
    <body name="xarm_base" pos="0 0 0">
      <geom class="arm_col" type="cylinder" size="0.06 0.06" pos="0 0 0.06"/>
{_arm(HAND)}
    </body>
  </worldbody>

  <actuator>
{chr(10).join(f'    <position name="act_{a[0]}" joint="{a[0]}" class="arm" ctrlrange="{a[3][0]:.5f} {a[3][1]:.5f}"/>' for a in ARM)}
{chr(10).join(f'    <position name="act_{f}_{j}" joint="{f}_{j}" class="hand" ctrlrange="{FINGER_RANGES[j][0]} {FINGER_RANGES[j][1]}"/>' for f, _ in FINGERS for j in ("mcp", "rot", "pip", "dip"))}
{chr(10).join(f'    <position name="act_thumb_{j}" joint="thumb_{j}" class="hand" ctrlrange="{THUMB_RANGES[j][0]} {THUMB_RANGES[j][1]}"/>' for j in ("cmc", "axl", "mcp", "ipl"))}
  </actuator>
</mujoco>
"""


if __name__ == "__main__":
    OUT.write_text(build())
    print(f"wrote {OUT}")
