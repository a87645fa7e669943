"""A tiny hand-like MJCF for the tactile tests: a moving palm with two fingers (capsule, box,
sphere+cylinder links on hinges), 4 tactile node sites, a free cube and a table plane; and the
tactile tests' random generator, seeded per test."""

import zlib

import mujoco
import numpy as np
import pytest


def rng_for(name: str) -> np.random.Generator:
    """A generator seeded by a test's own name: each test draws the same numbers whatever ran before
    it in its process (a module-level generator made them depend on pytest-xdist's split)."""
    return np.random.default_rng(zlib.crc32(name.encode()))


@pytest.fixture(autouse=True)
def rng_per_test(request):
    """Imported by a test module that draws from a module-level ``RNG``: reseeds it from each test's
    name before the test (`rng_for`)."""
    request.module.RNG = rng_for(request.node.name)


HAND_XML = """
<mujoco>
  <option gravity="0 0 -9.81" timestep="0.002"/>
  <worldbody>
    <geom name="table" type="plane" size="0.5 0.5 0.01"/>
    <body name="palm" pos="0 0 0.2">
      <joint name="px" type="slide" axis="1 0 0"/>
      <joint name="pz" type="slide" axis="0 0 1"/>
      <joint name="prot" type="hinge" axis="0 0 1"/>
      <joint name="ptilt" type="hinge" axis="1 0 0"/>
      <geom name="palm" type="box" size="0.04 0.03 0.01"/>
      <geom name="palm_vis" type="sphere" size="0.05" contype="0" conaffinity="0"/>
      <site name="tactile_0_palm" pos="0 0 -0.01"/>
      <body name="f1" pos="0.04 0 0">
        <joint name="f1" type="hinge" axis="0 1 0"/>
        <geom name="f1" type="capsule" fromto="0 0 0 0.04 0 0" size="0.008"/>
        <site name="tactile_2_f1_distal" pos="0.035 0 -0.008"/>
        <site name="tactile_1_f1_proximal" pos="0.01 0 -0.008"/>
        <body name="f1tip" pos="0.04 0 0">
          <joint name="f1tip" type="hinge" axis="0 1 0"/>
          <geom name="tip_cyl" type="cylinder" size="0.007 0.01" pos="0.01 0 0" euler="0 90 0"/>
          <geom name="tip_ball" type="sphere" size="0.009" pos="0.02 0 0"/>
          <site name="tactile_3_tip" pos="0.02 0 -0.009"/>
        </body>
      </body>
      <body name="f2" pos="-0.04 0 0">
        <joint name="f2" type="hinge" axis="0 1 0"/>
        <geom name="f2" type="box" size="0.02 0.008 0.008" pos="-0.02 0 0"/>
      </body>
    </body>
    <body name="cube" pos="0 0 0.1">
      <freejoint/>
      <geom name="cube" type="box" size="0.025 0.025 0.025" mass="0.1"/>
    </body>
    <body name="probe" mocap="true">
      <geom name="probe" type="sphere" size="0.0002" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""

HAND_BODIES = ("palm", "f1", "f1tip", "f2")
PROBE_R = 0.0002


def hand_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(HAND_XML)
