"""Tactile simulation on the project's robot (envs/xml): sampling, node coverage and the default
force scale (the documented "1-2 N per fingertip for a ~1 mm press" claim)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from rgbs_jax import tactile as T

rc = pytest.importorskip("envs.robot.constants")

TIP_SPACING = {f"{f}_distal": 0.006 for f in ("index", "middle", "ring", "thumb")}


@pytest.fixture(scope="module")
def robot():
    m = mujoco.MjModel.from_xml_path(str(rc.XML_DIR / "pick_place.xml"))
    nodes = T.tactile_node_sites(m, rc.TACTILE_NODE_NAMES)
    samples = T.build_surface_samples(
        m, rc.HAND_BODY_NAMES, spacing=0.010, body_spacing=TIP_SPACING, max_points=512, nodes=nodes
    )
    cube = T.shape_from_mujoco_geoms(m, "cube")
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[: rc.NUM_ARM_JOINTS] = rc.ARM_HOME
    mujoco.mj_forward(m, d)
    return m, d, samples, cube, nodes


def test_every_node_has_points(robot):
    m, _, samples, _, nodes = robot
    assert 300 <= samples.num_points <= 512
    counts = np.bincount(samples.node_index + 1, minlength=rc.NUM_TACTILE_NODES + 1)
    assert counts[1:].min() >= 1
    assert len(nodes.names) == rc.NUM_TACTILE_NODES
    # every point of a node lies on the node's own link
    assert np.all(
        samples.body_id[samples.node_index >= 0] == nodes.body_id[samples.node_index[samples.node_index >= 0]]
    )


def test_facing_node_regions_on_the_robot(robot):
    m, _, _, _, nodes = robot
    s = T.build_surface_samples(
        m, rc.HAND_BODY_NAMES, spacing=0.010, body_spacing=TIP_SPACING, max_points=512, nodes=nodes, min_normal_dot=0.0
    )
    counts = np.bincount(s.node_index + 1, minlength=rc.NUM_TACTILE_NODES + 1)
    assert counts[1:].min() >= 1  # no node left empty
    for tip in rc.TIP_NAMES:  # back of the tip: no taxel
        b = m.body(f"{tip}_distal").id
        palmar_x = -1.0 if tip == "thumb" else 1.0
        back = (s.body_id == b) & (s.local_normal[:, 0] * palmar_x < -0.5)
        assert back.sum() > 3 and np.all(s.node_index[back] == -1)


def _press(m, d, tip, depth):
    """Put the cube's face ``depth`` (m) into the fingertip pad, face normal along the pad's
    palmar direction; everything at rest."""
    b = m.body(f"{tip}_distal").id
    rot = d.xmat[b].reshape(3, 3)
    pad = d.xpos[b] + rot @ np.array([0.0, 0.0, 0.03])  # pad sphere, r = 12 mm
    out = (-1.0 if tip == "thumb" else 1.0) * rot[:, 0]  # taxels' side of the link
    q = m.jnt_qposadr[m.body("cube").jntadr[0]]
    d2 = mujoco.MjData(m)
    d2.qpos[:] = d.qpos
    d2.qpos[q : q + 3] = pad + out * (0.012 + 0.025 - depth)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1))
    d2.qpos[q + 3 : q + 7] = quat
    mujoco.mj_forward(m, d2)
    return d2


@pytest.mark.parametrize("tip", ["index", "ring", "thumb"])
def test_default_force_scale_for_a_fingertip_press(robot, tip):
    m, d, samples, cube, _ = robot
    cfg = T.TactileConfig()
    fn = jax.jit(lambda xp, xm, cv, sc: T.simulate_tactile(samples, cube, xp, xm, cv, sc, cfg))
    k = rc.TIP_NAMES.index(tip)
    totals = []
    for depth in (-0.004, 0.0005, 0.001, 0.002):
        d2 = _press(m, d, tip, depth)
        assert (d2.ncon > 0) == (depth > 0)  # MuJoCo agrees on contact
        contacts, r = fn(*(jnp.asarray(getattr(d2, f)) for f in ("xpos", "xmat", "cvel", "subtree_com")))
        r = np.asarray(r)
        tip_total = r[8 * k : 8 * k + 8].sum()
        if tip != "thumb":  # the thumb's pad faces the fingers: the cube may touch them too
            assert np.isclose(r.sum(), tip_total)  # only that fingertip reads
        totals.append(tip_total)
    assert totals[0] == 0.0
    assert 0.5 < totals[2] < 3.0  # ~1 mm press: 1-2 N
    assert np.all(np.diff(totals) > 0)
