"""The occlusion probe (`rgbs_jax.bench.occlusion`): object corners, the hand-object contact test,
the per-group summary, and (slow) the first evaluation states against the session-10 record."""

from __future__ import annotations

import json
import os

import mujoco
import numpy as np
import pytest

from rgbs_jax.bench import occlusion

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

SCENE = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="box" pos="0.1 0.2 0.3" euler="0 0 90">
      <freejoint/>
      <geom type="box" size="0.01 0.02 0.03"/>
      <geom type="sphere" size="0.005" pos="0 0 0.05" contype="0" conaffinity="0"/>
    </body>
    <body name="finger" pos="0.5 0 0.05">
      <freejoint/>
      <geom type="sphere" size="0.05"/>
    </body>
  </worldbody>
</mujoco>
"""


def _scene():
    m = mujoco.MjModel.from_xml_string(SCENE)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d, mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "box")


def test_object_points_are_the_box_corners_then_the_centre():
    m, d, box = _scene()
    pts = occlusion.object_points(m, d, box)
    assert pts.shape == (9, 3)  # the visual-only sphere (no contype / conaffinity) is not a collision geom
    np.testing.assert_allclose(pts[-1], [0.1, 0.2, 0.3], atol=1e-9)
    # rotated 90 degrees about z: the box's x half-size 0.01 lies along world y, its y (0.02) along x
    offsets = np.sort(np.abs(pts[:-1] - pts[-1]), axis=0)
    np.testing.assert_allclose(offsets, np.tile([0.02, 0.01, 0.03], (8, 1)), atol=1e-9)
    assert len({tuple(np.round(p, 9)) for p in pts[:-1]}) == 8


def test_touching_counts_robot_geoms_not_the_world():
    m, d, box = _scene()
    finger = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "finger")
    d.qpos[2] = 0.03  # the box resting on the floor (world body 0): no touch
    mujoco.mj_forward(m, d)
    assert d.ncon > 0 and not occlusion.touching(m, d, box)
    d.qpos[2] = 0.5
    d.qpos[7:10] = [0.1, 0.2 + 0.01 + 0.05 - 1e-3, 0.5]  # the finger sphere pressing the box's side (world y: its x)
    mujoco.mj_forward(m, d)
    assert occlusion.touching(m, d, box) and occlusion.touching(m, d, finger)


def test_summary_by_group():
    rows = [
        {
            "first_contact_step": 50,
            "hidden_at_start": True,
            "centre_hidden_at_start": True,
            "hidden_share_before_contact": 1.0,
            "success": True,
        },
        {
            "first_contact_step": 66,
            "hidden_at_start": True,
            "centre_hidden_at_start": False,
            "hidden_share_before_contact": 0.5,
            "success": False,
        },
        {
            "first_contact_step": -1,
            "hidden_at_start": False,
            "centre_hidden_at_start": False,
            "hidden_share_before_contact": 0.0,
            "success": False,
        },
    ]
    groups = {g["states"]: g for g in occlusion.summary(rows, [True, True, False])}
    assert groups["all"]["n"] == 3 and groups["all"]["first_contact"] == {"median": 58, "min": 50, "max": 66}
    assert groups["all"]["hidden_share_of_reach"] == pytest.approx(0.5)
    assert groups["demo range"]["centre_hidden_at_start"] == 0.5 and groups["demo range"]["expert_success"] == 0.5
    assert groups["outer ring"]["first_contact"] is None
    md = occlusion.summary_markdown(rows, [True, True, False])
    assert (
        "| all | 3 | 67% | 33% | 50% | 58 (50-66) | 33% |" in md
        and "| outer ring | 1 | 0% | 0% | 0% | never | 0% |" in md
    )
    assert [g["states"] for g in occlusion.summary(rows[:1], [True])] == ["all", "demo range"]


@pytest.mark.slow  # the scripted expert on MuJoCo C for two states (~25 s of CPU)
def test_first_states_match_the_session10_record(tmp_path):
    out = tmp_path / "occ.json"
    assert occlusion.main(["--states", "2", "--steps", "70", "--json", str(out)]) == 0
    got = json.loads(out.read_text())["rows"]
    with open(os.path.join(ROOT, "bench/raw/2026-12-16-cpu-session10/occlusion_probe.json")) as f:
        want = json.load(f)["rows"][:2]
    for g, w in zip(got, want):
        for k in ("first_contact_step", "hidden_at_start", "centre_hidden_at_start", "hidden_share_before_contact"):
            assert g[k] == w[k], (g["index"], k)
