"""Surface samples: on the geoms (per mj_geomDistance), uniform, node regions, FK and velocities
(vs mj_objectVelocity and finite differences of mj_kinematics positions)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tactile_test_scene import HAND_BODIES, HAND_XML, PROBE_R, hand_model, rng_per_test  # noqa: F401 (autouse fixture)

from rgbs_jax.tactile import sample_points as sp

RNG = np.random.default_rng(0)  # reseeded before each test by rng_per_test


@pytest.fixture(scope="module")
def model():
    return hand_model()


@pytest.fixture(scope="module")
def samples(model):
    return sp.build_surface_samples(
        model, HAND_BODIES, spacing=0.006, max_points=None, nodes=sp.tactile_node_sites(model)
    )


def _random_state(m, scale=0.5):
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[: m.nq - 7] += RNG.uniform(-scale, scale, m.nq - 7)
    d.qpos[m.nq - 7 : m.nq - 4] += RNG.uniform(-0.05, 0.05, 3)
    quat = RNG.normal(size=4)
    d.qpos[m.nq - 4 :] = quat / np.linalg.norm(quat)
    d.qvel[:] = RNG.normal(size=m.nv)
    mujoco.mj_forward(m, d)
    return d


def test_deterministic(model, samples):
    again = sp.build_surface_samples(
        model, HAND_BODIES, spacing=0.006, max_points=None, nodes=sp.tactile_node_sites(model)
    )
    for a, b in zip(jax.tree_util.tree_leaves(samples), jax.tree_util.tree_leaves(again)):
        np.testing.assert_array_equal(a, b)


def test_points_on_geom_surfaces_in_a_random_pose(model, samples):
    """World points are on their geoms' surfaces and normals are outward (oracle: mj_geomDistance)."""
    m = model
    d = _random_state(m)
    pts = np.asarray(sp.samples_to_world(samples, d.xpos, d.xmat))
    nrm = np.asarray(sp.normals_to_world(samples, d.xmat))
    probe = m.geom("probe").id
    pick = RNG.choice(samples.num_points, 120, replace=False)
    for i in pick:
        g = int(samples.geom_id[i])
        dist = []
        for step in (0.0, 1e-3, -1e-3):
            d.mocap_pos[0] = pts[i] + step * nrm[i]
            mujoco.mj_kinematics(m, d)
            dist.append(mujoco.mj_geomDistance(m, d, probe, g, 1.0, None) + PROBE_R)
        assert abs(dist[0]) < 2e-5, (i, m.geom(g).name, dist)
        # convex geom: outward along the normal the distance grows at unit rate; inward it goes
        # negative (less than 1 mm deep near an edge)
        assert abs(dist[1] - 1e-3) < 2e-5, (i, m.geom(g).name, dist)
        assert -1e-3 - 2e-5 < dist[2] < -1e-4, (i, m.geom(g).name, dist)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)


def test_visual_geoms_skipped_and_buried_points_dropped(model, samples):
    names = {model.geom(int(g)).name for g in np.unique(samples.geom_id)}
    assert names == {"palm", "f1", "tip_cyl", "tip_ball", "f2"}  # not palm_vis
    # no sample of one fingertip geom lies inside the other one (oracle: mj_geomDistance)
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    pts = np.asarray(sp.samples_to_world(samples, d.xpos, d.xmat))
    probe = model.geom("probe").id
    tip = [model.geom("tip_cyl").id, model.geom("tip_ball").id]
    for i in np.nonzero(np.isin(samples.geom_id, tip))[0]:
        other = tip[1] if samples.geom_id[i] == tip[0] else tip[0]
        d.mocap_pos[0] = pts[i]
        mujoco.mj_kinematics(model, d)
        assert mujoco.mj_geomDistance(model, d, probe, other, 1.0, None) + PROBE_R > -1e-5


def test_roughly_uniform_spacing(model):
    spacing = 0.005
    s = sp.build_surface_samples(model, ["palm", "f1"], spacing=spacing, max_points=None)
    for g, area in (
        (model.geom("palm").id, 2 * (0.08 * 0.06 + 0.08 * 0.02 + 0.06 * 0.02)),
        (model.geom("f1").id, 2 * np.pi * 0.008 * 0.04 + 4 * np.pi * 0.008**2),
    ):
        p = s.local_pos[s.geom_id == g].astype(np.float64)
        assert 0.8 < len(p) * spacing**2 / area < 1.25  # density ~ 1 / spacing^2
        nn = np.sort(np.linalg.norm(p[:, None] - p[None], axis=-1), axis=1)[:, 1]
        assert 0.5 * spacing < np.median(nn) < 1.3 * spacing
        assert nn.max() < 2.0 * spacing  # no holes


def test_max_points_and_body_spacing(model):
    s = sp.build_surface_samples(model, HAND_BODIES, spacing=0.004, max_points=150)
    assert 100 <= s.num_points <= 150 and s.spacing > 0.004
    dense = sp.build_surface_samples(model, HAND_BODIES, spacing=0.01, body_spacing={"f1tip": 0.003}, max_points=None)
    coarse = sp.build_surface_samples(model, HAND_BODIES, spacing=0.01, max_points=None)
    tip = model.body("f1tip").id
    palm = model.body("palm").id
    assert np.sum(dense.body_id == tip) > 5 * np.sum(coarse.body_id == tip)
    assert np.sum(dense.body_id == palm) == np.sum(coarse.body_id == palm)


def test_node_assignment_vs_world_frame_bruteforce(model, samples):
    nodes = sp.tactile_node_sites(model)
    assert nodes.names == ("tactile_0_palm", "tactile_1_f1_proximal", "tactile_2_f1_distal", "tactile_3_tip")
    d = _random_state(model)
    pts = np.asarray(sp.samples_to_world(samples, d.xpos, d.xmat))
    site_ids = [model.site(n).id for n in nodes.names]
    site_world = d.site_xpos[site_ids]  # MuJoCo's own FK
    site_body = model.site_bodyid[site_ids]
    for i in range(samples.num_points):
        same = np.nonzero(site_body == samples.body_id[i])[0]
        expected = -1 if len(same) == 0 else same[np.argmin(np.linalg.norm(site_world[same] - pts[i], axis=1))]
        assert samples.node_index[i] == expected
    f2 = model.body("f2").id
    assert np.all(samples.node_index[samples.body_id == f2] == -1)
    assert set(np.unique(samples.node_index)) == {-1, 0, 1, 2, 3}
    # a radius limit leaves far points of node bodies without a node
    near = sp.assign_nodes(samples.body_id, samples.local_pos, nodes, max_node_distance=0.01)
    dist = np.linalg.norm(samples.local_pos - nodes.local_pos[np.maximum(near, 0)], axis=1)
    assert np.all(dist[near >= 0] <= 0.01 + 1e-7)
    assert np.sum(near == -1) > np.sum(samples.node_index == -1)


def test_node_site_errors():
    bad = HAND_XML.replace("tactile_3_tip", "tactile_5_tip")
    with pytest.raises(ValueError, match="missing"):
        sp.tactile_node_sites(mujoco.MjModel.from_xml_string(bad))
    dup = HAND_XML.replace("tactile_3_tip", "tactile_2_tip")
    with pytest.raises(ValueError, match="twice"):
        sp.tactile_node_sites(mujoco.MjModel.from_xml_string(dup))
    m = hand_model()
    with pytest.raises(ValueError, match="no body named 'thumb'"):
        sp.build_surface_samples(m, ["palm", "thumb"])
    with pytest.raises(TypeError, match="body_names"):
        sp.build_surface_samples(m, "palm")
    with pytest.raises(ValueError, match="spacing"):
        sp.build_surface_samples(m, ["palm"], spacing=0.0)
    with pytest.raises(ValueError, match="duplicates"):
        sp.build_surface_samples(m, ["palm", "f1", "palm"])
    with pytest.raises(ValueError, match="body_spacing"):
        sp.build_surface_samples(m, ["palm"], body_spacing={"f1": 0.01})
    with pytest.raises(ValueError, match="type"):  # a plane is not a hand
        sp.build_surface_samples(m, ["world"])


def test_velocity_from_cvel_vs_mj_object_velocity(model, samples):
    """mj_objectVelocity (world axes) of a body is taken at its CoM ``xipos``, of a site at
    ``site_xpos``; point_velocity at those points must agree."""
    m = model
    d = _random_state(m)
    res = np.zeros(6)
    cvel, com = jnp.asarray(d.cvel), jnp.asarray(d.subtree_com)
    for b in range(1, m.nbody):
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, b, res, 0)
        v = sp.point_velocity(jnp.asarray(d.xipos[b]), b, int(m.body_rootid[b]), cvel, com)
        np.testing.assert_allclose(np.asarray(v), res[3:], atol=1e-5)
    for s in range(m.nsite):
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, s, res, 0)
        b = int(m.site_bodyid[s])
        v = sp.point_velocity(jnp.asarray(d.site_xpos[s]), b, int(m.body_rootid[b]), cvel, com)
        np.testing.assert_allclose(np.asarray(v), res[3:], atol=1e-5)
    assert np.abs(res[3:]).max() > 0.1


def test_velocity_from_cvel_vs_finite_differences(model, samples):
    m = model
    d = _random_state(m)
    h = 1e-6
    fd = _fd_points(m, d, samples, h)
    v = np.asarray(
        sp.samples_velocity(
            samples, sp.samples_to_world(samples, d.xpos, d.xmat), jnp.asarray(d.cvel), jnp.asarray(d.subtree_com)
        )
    )
    assert np.abs(fd).max() > 0.1  # really moving
    np.testing.assert_allclose(v, fd, atol=1e-4)


def _fd_points(m, d, samples, h):
    """Central difference of the sample points' world positions along qvel (NumPy, float64)."""
    out = []
    for sign in (1.0, -1.0):
        d2 = mujoco.MjData(m)
        d2.qpos[:] = d.qpos
        mujoco.mj_integratePos(m, d2.qpos, d.qvel, sign * h)
        mujoco.mj_kinematics(m, d2)
        rot = d2.xmat.reshape(-1, 3, 3)[samples.body_id]
        out.append(d2.xpos[samples.body_id] + np.einsum("pij,pj->pi", rot, samples.local_pos.astype(np.float64)))
    return (out[0] - out[1]) / (2 * h)


def test_jit_vmap_over_worlds(model, samples):
    ds = [_random_state(model) for _ in range(3)]
    xpos = jnp.asarray(np.stack([d.xpos for d in ds]), jnp.float32)
    xmat = jnp.asarray(np.stack([d.xmat for d in ds]), jnp.float32)  # (W, nbody, 9)
    cvel = jnp.asarray(np.stack([d.cvel for d in ds]), jnp.float32)
    com = jnp.asarray(np.stack([d.subtree_com for d in ds]), jnp.float32)

    def one(xp, xm, cv, sc):
        p = sp.samples_to_world(samples, xp, xm)
        return p, sp.samples_velocity(samples, p, cv, sc)

    p, v = jax.jit(jax.vmap(one))(xpos, xmat, cvel, com)
    assert p.shape == (3, samples.num_points, 3) and v.shape == p.shape
    for w, d in enumerate(ds):
        np.testing.assert_allclose(np.asarray(v[w]), _fd_points(model, d, samples, 1e-6), atol=1e-4)


def test_node_regions_can_require_facing_the_node(model):
    nodes = sp.tactile_node_sites(model)
    s = sp.build_surface_samples(model, HAND_BODIES, spacing=0.004, max_points=None, nodes=nodes, min_normal_dot=0.0)
    f1 = model.body("f1").id
    on_f1 = s.body_id == f1
    # f1's node sites sit on the capsule's -z side: the +z (dorsal) half now belongs to no node
    dorsal = on_f1 & (s.local_normal[:, 2] > 0.05)
    palmar = on_f1 & (s.local_normal[:, 2] < -0.05)
    assert dorsal.sum() > 10 and np.all(s.node_index[dorsal] == -1)
    assert np.all(s.node_index[palmar] >= 1)
    # node normals: the sites sit on the -z side of their links (tip site under the ball)
    nn = sp.node_surface_normals(model, nodes)
    np.testing.assert_allclose(nn[1:], np.tile([0.0, 0.0, -1.0], (3, 1)), atol=1e-6)
    # every assigned point's normal faces its node's normal
    mine = s.node_index >= 0
    assert np.all(np.sum(s.local_normal[mine] * nn[s.node_index[mine]], axis=1) >= -1e-6)
    with pytest.raises(ValueError, match="min_normal_dot"):
        sp.assign_nodes(s.body_id, s.local_pos, nodes, min_normal_dot=0.0)
    with pytest.raises(ValueError, match="min_normal_dot"):
        sp.assign_nodes(s.body_id, s.local_pos, nodes, local_normal=s.local_normal, node_normal=nn, min_normal_dot=2.0)
