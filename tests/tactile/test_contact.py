"""Contact model properties, a NumPy reimplementation, node readings and the whole pipeline on a
MuJoCo scene (distances from mj_geomDistance as the independent oracle)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tactile_test_scene import HAND_BODIES, PROBE_R, hand_model, rng_per_test  # noqa: F401 (autouse fixture)

from rgbs_jax import tactile as T

RNG = np.random.default_rng(0)  # reseeded before each test by rng_per_test


CFG = T.TactileConfig(num_nodes=4, node_limit=(3.0, 3.0, 3.0, 0.5))


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _random_inputs(p, scale_v=0.05):
    pts = RNG.normal(size=(p, 3)) * 0.05
    vel = RNG.normal(size=(p, 3)) * scale_v
    dist = RNG.uniform(-0.004, 0.004, size=p)
    nrm = _unit(RNG.normal(size=(p, 3)))
    ovel = RNG.normal(size=(p, 3)) * scale_v
    return [jnp.asarray(x, jnp.float32) for x in (pts, vel, dist, nrm, ovel)]


def _numpy_contacts(vel, dist, nrm, ovel, cfg):
    """Independent reimplementation of the documented model, one point at a time."""
    forces, mags = [], []
    for v, d, n, vo in zip(vel, dist, nrm, ovel):
        if d >= cfg.band:
            forces.append(np.zeros(3))
            mags.append(0.0)
            continue
        rel = v - vo
        approach = -np.dot(rel, n)
        fn = max(0.0, cfg.stiffness * (cfg.band - d) + cfg.damping * approach)
        vt = rel - np.dot(rel, n) * n
        ft = -cfg.friction * fn * vt / np.sqrt(np.dot(vt, vt) + cfg.slip_velocity**2)
        forces.append(fn * n + ft)
        mags.append(np.linalg.norm(fn * n + ft))
    return np.array(forces), np.array(mags)


def test_matches_numpy_reference():
    pts, vel, dist, nrm, ovel = _random_inputs(300)
    c = jax.jit(T.compute_contacts, static_argnames="cfg")(pts, vel, dist, nrm, ovel, cfg=CFG)
    f_ref, m_ref = _numpy_contacts(*(np.asarray(x, np.float64) for x in (vel, dist, nrm, ovel)), CFG)
    np.testing.assert_allclose(np.asarray(c.forces), f_ref, atol=1e-5, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(c.magnitudes), m_ref, atol=1e-5, rtol=1e-4)
    np.testing.assert_array_equal(np.asarray(c.active), np.asarray(dist) < CFG.band)
    assert 0 < np.sum(m_ref > 0) < 300


def test_no_contact_gives_zero():
    pts, vel, _, nrm, ovel = _random_inputs(50)
    far = jnp.full((50,), CFG.band + 1e-4)
    c = T.compute_contacts(pts, vel, far, nrm, ovel, CFG)
    assert not np.any(np.asarray(c.active))
    assert np.all(np.asarray(c.forces) == 0) and np.all(np.asarray(c.magnitudes) == 0)
    r = T.node_readings(c, jnp.arange(50) % 4, CFG)
    assert np.all(np.asarray(r) == 0)


def test_force_grows_with_penetration_and_never_pulls():
    n = 200
    dist = jnp.linspace(CFG.band + 2e-3, -6e-3, n)  # moving in
    nrm = jnp.tile(jnp.array([0.0, 0.0, 1.0]), (n, 1))
    zeros = jnp.zeros((n, 3))
    c = T.compute_contacts(zeros, zeros, dist, nrm, zeros, CFG)
    fn = np.asarray(c.normal_force)
    assert np.all(np.diff(fn) >= 0)
    active = np.asarray(dist) < CFG.band
    assert np.all(np.diff(fn[active]) > 0) and np.all(fn[~active] == 0)
    # touching inside the band (distance > 0) already reads a small positive force
    inside_band = (np.asarray(dist) > 0) & active
    assert np.all(fn[inside_band] > 0)
    np.testing.assert_allclose(fn[active], CFG.stiffness * (CFG.band - np.asarray(dist)[active]), rtol=1e-5)
    # random inputs with fast separation: still never negative
    pts, vel, dist, nrm, ovel = _random_inputs(500, scale_v=1.0)
    c = T.compute_contacts(pts, vel, dist, nrm, ovel, CFG)
    assert np.all(np.asarray(c.normal_force) >= 0)
    assert np.all(np.sum(np.asarray(c.forces) * np.asarray(nrm), -1) >= -1e-6)  # pushes only


def test_damping_term():
    n = 3
    dist = jnp.full((n,), -1e-3)
    nrm = jnp.tile(jnp.array([0.0, 0.0, 1.0]), (n, 1))
    # hand points moving towards the object (-z), at rest, away from it (+z); object at rest
    vel = jnp.array([[0.0, 0.0, -0.1], [0.0, 0.0, 0.0], [0.0, 0.0, 0.1]])
    c = T.compute_contacts(jnp.zeros((n, 3)), vel, dist, nrm, jnp.zeros((n, 3)), CFG)
    fn = np.asarray(c.normal_force)
    spring = CFG.stiffness * (CFG.band + 1e-3)
    np.testing.assert_allclose(fn, [spring + 0.1 * CFG.damping, spring, spring - 0.1 * CFG.damping], rtol=1e-5)
    # the object moving into a resting hand is the same approach
    c2 = T.compute_contacts(jnp.zeros((n, 3)), jnp.zeros((n, 3)), dist, nrm, -vel, CFG)
    np.testing.assert_allclose(np.asarray(c2.normal_force), fn, rtol=1e-6)


def test_friction_opposes_slip_and_respects_the_cone():
    pts, vel, dist, nrm, ovel = _random_inputs(1000, scale_v=0.2)
    c = T.compute_contacts(pts, vel, dist, nrm, ovel, CFG)
    n = np.asarray(nrm)
    f = np.asarray(c.forces)
    fn = np.asarray(c.normal_force)
    ft = f - np.sum(f * n, -1, keepdims=True) * n
    rel = np.asarray(vel) - np.asarray(ovel)
    vt = rel - np.sum(rel * n, -1, keepdims=True) * n
    np.testing.assert_allclose(np.sum(f * n, -1), fn, atol=1e-5)
    assert np.all(np.linalg.norm(ft, axis=-1) <= CFG.friction * fn + 1e-6)
    slipping = (fn > 0.05) & (np.linalg.norm(vt, axis=-1) > 1e-3)
    cosang = np.sum(ft * vt, -1)[slipping] / (np.linalg.norm(ft, axis=-1) * np.linalg.norm(vt, axis=-1))[slipping]
    np.testing.assert_allclose(cosang, -1.0, atol=1e-4)
    # fast slip approaches the Coulomb limit
    fast = slipping & (np.linalg.norm(vt, axis=-1) > 20 * CFG.slip_velocity)
    assert np.all(np.linalg.norm(ft, axis=-1)[fast] > 0.99 * CFG.friction * fn[fast])


def test_zero_slip_is_finite_and_differentiable():
    n = 4
    nrm = jnp.tile(jnp.array([0.0, 0.0, 1.0]), (n, 1))
    dist = jnp.array([-1e-3, 0.0, CFG.band, 0.01])  # active, edge, inactive

    def total(vel):
        c = T.compute_contacts(jnp.zeros((n, 3)), vel, dist, nrm, jnp.zeros((n, 3)), CFG)
        return jnp.sum(c.magnitudes) + jnp.sum(c.forces)

    vel = jnp.zeros((n, 3))
    c = T.compute_contacts(jnp.zeros((n, 3)), vel, dist, nrm, jnp.zeros((n, 3)), CFG)
    f = np.asarray(c.forces)
    assert np.all(np.isfinite(f)) and np.all(f[:, :2] == 0)  # no friction at zero slip
    g = jax.grad(total)(vel)
    assert np.all(np.isfinite(np.asarray(g)))
    assert np.abs(np.asarray(g)[0, 0]) > 0  # friction responds to slip


def test_node_readings_sum_and_saturate():
    pts, vel, dist, nrm, ovel = _random_inputs(400)
    c = T.compute_contacts(pts, vel, dist, nrm, ovel, CFG)
    node = jnp.asarray(RNG.integers(-1, 4, 400), jnp.int32)
    mags = np.asarray(c.magnitudes)
    raw = np.array([mags[np.asarray(node) == k].sum() for k in range(4)])
    limit = np.array(CFG.node_limit)
    np.testing.assert_allclose(np.asarray(T.node_readings(c, node, CFG)), np.minimum(raw, limit), rtol=1e-5)
    smooth = T.TactileConfig(num_nodes=4, node_limit=CFG.node_limit, saturation="smooth")
    np.testing.assert_allclose(np.asarray(T.node_readings(c, node, smooth)), limit * np.tanh(raw / limit), rtol=1e-5)
    normal = T.TactileConfig(num_nodes=4, node_limit=1e6, reading="normal")
    fn = np.asarray(c.normal_force)
    np.testing.assert_allclose(
        np.asarray(T.node_readings(c, node, normal)), [fn[np.asarray(node) == k].sum() for k in range(4)], rtol=1e-5
    )
    assert raw.min() > limit.min()  # saturation exercised


@pytest.mark.parametrize(
    "field,value",
    [
        ("stiffness", 0.0),
        ("stiffness", -1.0),
        ("damping", -0.1),
        ("friction", float("nan")),
        ("band", 0.0),
        ("slip_velocity", -1e-3),
        ("node_limit", 0.0),
        ("node_limit", (1.0, 2.0)),
        ("num_nodes", 0),
        ("num_nodes", True),
        ("reading", "peak"),
        ("stiffness", "1"),
        ("saturation", "soft"),
    ],
)
def test_config_refuses_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        T.TactileConfig(**{field: value})


def test_config_is_hashable_and_normalises_limits():
    cfg = T.TactileConfig(num_nodes=2, node_limit=np.array([1.0, 2.0]))
    assert cfg.node_limit == (1.0, 2.0) and hash(cfg) == hash(T.TactileConfig(num_nodes=2, node_limit=(1.0, 2.0)))


def test_shape_errors():
    pts, vel, dist, nrm, ovel = _random_inputs(10)
    with pytest.raises(ValueError, match="sdf_dist"):
        T.compute_contacts(pts, vel, dist[:5], nrm, ovel, CFG)
    with pytest.raises(ValueError, match="obj_point_vel"):
        T.compute_contacts(pts, vel, dist, nrm, ovel[:, :2], CFG)


# ---------------------------------------------------------------------------------------------
# whole pipeline on the test scene


@pytest.fixture(scope="module")
def scene():
    m = hand_model()
    samples = T.build_surface_samples(m, HAND_BODIES, spacing=0.004, max_points=None, nodes=T.tactile_node_sites(m))
    cube = T.shape_from_mujoco_geoms(m, "cube")
    return m, samples, cube


def _pressed_state(m, depth, rng):
    """Fingertip ball pressing ``depth`` into the cube's top face; random velocities."""
    d = mujoco.MjData(m)
    d.qpos[m.jnt_qposadr[m.joint("f1").id]] = 0.3
    mujoco.mj_forward(m, d)
    ball = d.geom_xpos[m.geom("tip_ball").id]
    cube_qadr = m.jnt_qposadr[m.body("cube").jntadr[0]]
    d.qpos[cube_qadr : cube_qadr + 3] = ball - [0.0, 0.0, 0.009 + 0.025 - depth]
    d.qpos[cube_qadr + 3 : cube_qadr + 7] = [1, 0, 0, 0]
    d.qvel[:] = rng.normal(size=m.nv) * 0.05
    mujoco.mj_forward(m, d)
    return d


def test_pipeline_matches_mj_geomdistance_oracle(scene):
    """simulate_tactile vs distances from mj_geomDistance and velocities from finite differences,
    pushed through the NumPy contact reference and summed per node in NumPy."""
    m, samples, cube = scene
    d = _pressed_state(m, 1e-3, RNG)
    contacts, readings = jax.jit(T.simulate_tactile, static_argnames="cfg")(
        samples, cube, d.xpos, d.xmat, d.cvel, d.subtree_com, cfg=CFG
    )
    # oracle distances
    pts = np.asarray(contacts.positions, np.float64)
    probe, cube_geom = m.geom("probe").id, m.geom("cube").id
    d_or = mujoco.MjData(m)
    d_or.qpos[:] = d.qpos
    ref_dist = np.zeros(len(pts))
    for i, p in enumerate(pts):
        d_or.mocap_pos[0] = p
        mujoco.mj_kinematics(m, d_or)
        ref_dist[i] = mujoco.mj_geomDistance(m, d_or, probe, cube_geom, 1.0, None) + PROBE_R
    np.testing.assert_allclose(np.asarray(contacts.distance), ref_dist, atol=3e-6)
    # oracle velocities: central differences of hand points and of cube material points
    h = 1e-6
    hand_p, cube_p = [], []
    cube_b = m.body("cube").id
    for sign in (1.0, -1.0):
        d2 = mujoco.MjData(m)
        d2.qpos[:] = d.qpos
        mujoco.mj_integratePos(m, d2.qpos, d.qvel, sign * h)
        mujoco.mj_kinematics(m, d2)
        rot = d2.xmat.reshape(-1, 3, 3)
        hand_p.append(
            d2.xpos[samples.body_id]
            + np.einsum("pij,pj->pi", rot[samples.body_id], samples.local_pos.astype(np.float64))
        )
        local = (pts - d.xpos[cube_b]) @ d.xmat[cube_b].reshape(3, 3)  # fixed in the cube
        cube_p.append(d2.xpos[cube_b] + local @ rot[cube_b].T)
    v_hand = (hand_p[0] - hand_p[1]) / (2 * h)
    v_cube = (cube_p[0] - cube_p[1]) / (2 * h)
    normal = np.asarray(contacts.normals, np.float64)
    f_ref, m_ref = _numpy_contacts(v_hand, ref_dist, normal, v_cube, CFG)
    np.testing.assert_allclose(np.asarray(contacts.forces), f_ref, atol=2e-4)
    raw = np.array([m_ref[samples.node_index == k].sum() for k in range(4)])
    np.testing.assert_allclose(np.asarray(readings), np.minimum(raw, CFG.node_limit), atol=1e-3)
    # only the fingertip touches: the tip node reads, the palm and proximal nodes do not
    assert readings[3] > 0 and readings[0] == 0 and readings[1] == 0
    touching = set(np.unique(samples.geom_id[np.asarray(contacts.active)]))
    assert touching <= {m.geom("tip_ball").id, m.geom("tip_cyl").id} and touching
    # forces on the hand point out of the cube's top face (+z) on average
    assert np.asarray(contacts.forces).sum(0)[2] > 0


def test_pressing_harder_reads_more(scene):
    m, samples, cube = scene
    cfg = T.TactileConfig(num_nodes=4, node_limit=1e3, damping=0.0)
    rng = np.random.default_rng(0)
    reads = []
    for depth in (-3e-3, -1e-3, 0.0, 1e-3, 2e-3, 3e-3):
        d = _pressed_state(m, depth, rng)
        _, r = T.simulate_tactile_from_data(samples, cube, d, cfg)
        reads.append(float(r[3]))
    assert reads[0] == 0.0  # 3 mm away: outside band
    assert reads[1] > 0.0  # 1 mm away: in the band
    assert np.all(np.diff(reads[1:]) > 0)


def test_several_objects_take_the_nearest(scene):
    m, samples, cube = scene
    table = T.Shape(parts=(T.make_primitive("plane", ()),), body_id=0, root_id=0)
    d = _pressed_state(m, 1e-3, RNG)
    c1, r1 = T.simulate_tactile_from_data(samples, cube, d, CFG)
    c2, r2 = T.simulate_tactile_from_data(samples, (cube, table), d, CFG)
    # the table is ~0.2 m below the hand: nothing changes
    np.testing.assert_allclose(np.asarray(c2.forces), np.asarray(c1.forces))
    # lower the whole hand onto the table: palm points now touch the plane, the cube still counts
    d.qpos[m.jnt_qposadr[m.joint("pz").id]] = -0.2 + 0.0085  # palm bottom 1.5 mm deep
    mujoco.mj_forward(m, d)
    c3, r3 = T.simulate_tactile_from_data(samples, (cube, table), d, CFG)
    c4, _ = T.simulate_tactile_from_data(samples, cube, d, CFG)
    palm = samples.body_id == m.body("palm").id
    np.testing.assert_allclose(
        np.asarray(c3.distance), np.minimum(np.asarray(c4.distance), np.asarray(c3.positions)[:, 2]), atol=1e-6
    )
    assert np.asarray(c3.active)[palm].sum() > 20 and r3[0] > 0


def test_jit_vmap_over_worlds(scene):
    m, samples, cube = scene
    cfg = T.TactileConfig(num_nodes=4, node_limit=100.0, damping=0.0)
    rng = np.random.default_rng(3)
    ds = [_pressed_state(m, depth, rng) for depth in (1e-3, 2e-3, -5e-3)]

    def stack(name):
        return jnp.asarray(np.stack([getattr(d, name) for d in ds]), jnp.float32)

    fn = jax.jit(jax.vmap(lambda xp, xm, cv, sc: T.simulate_tactile(samples, cube, xp, xm, cv, sc, cfg)))
    contacts, readings = fn(stack("xpos"), stack("xmat"), stack("cvel"), stack("subtree_com"))
    assert readings.shape == (3, 4) and contacts.forces.shape == (3, samples.num_points, 3)
    for w, d in enumerate(ds):
        _, r = T.simulate_tactile_from_data(samples, cube, d, cfg)
        np.testing.assert_allclose(np.asarray(readings[w]), np.asarray(r), rtol=1e-4, atol=1e-5)
    assert np.all(np.asarray(readings[2]) == 0) and readings[1, 3] > readings[0, 3]


def test_pipeline_input_errors(scene):
    m, samples, cube = scene
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    with pytest.raises(ValueError, match="cvel"):
        T.simulate_tactile(samples, cube, d.xpos, d.xmat, d.cvel[:, :3], d.subtree_com, CFG)
    with pytest.raises(ValueError, match="xmat"):
        T.simulate_tactile(samples, cube, d.xpos, d.xmat[:, :4], d.cvel, d.subtree_com, CFG)
    with pytest.raises(ValueError, match="body_id"):
        T.simulate_tactile(samples, T.union_of_boxes([[0.1] * 3]), d.xpos, d.xmat, d.cvel, d.subtree_com, CFG)
    with pytest.raises(TypeError, match="Shape"):
        T.simulate_tactile(samples, ("cube",), d.xpos, d.xmat, d.cvel, d.subtree_com, CFG)


def test_pipeline_gradients_are_finite(scene):
    """d(readings)/d(body poses, velocities) exists and is finite, in and out of contact."""
    m, samples, cube = scene
    cfg = T.TactileConfig(num_nodes=4, node_limit=100.0, saturation="smooth")
    d = _pressed_state(m, 1e-3, RNG)
    args = [jnp.asarray(getattr(d, f), jnp.float32) for f in ("xpos", "xmat", "cvel", "subtree_com")]

    def loss(xp, cv):
        return jnp.sum(T.simulate_tactile(samples, cube, xp, args[1], cv, args[3], cfg)[1])

    g_pos, g_vel = jax.jit(jax.grad(loss, argnums=(0, 1)))(args[0], args[2])
    assert np.all(np.isfinite(np.asarray(g_pos))) and np.all(np.isfinite(np.asarray(g_vel)))
    cube_b = m.body("cube").id
    assert np.abs(np.asarray(g_pos)[cube_b]).max() > 0  # moving the cube matters
    # pushing the cube up (+z, into the fingertip above it) increases the tip reading
    assert float(g_pos[cube_b, 2]) > 0


def test_vmap_over_worlds_and_object_sizes(scene):
    """Domain randomisation: one jit(vmap) over worlds with differently sized cubes."""
    m, samples, cube = scene
    cfg = T.TactileConfig(num_nodes=4, node_limit=100.0, damping=0.0)
    d = _pressed_state(m, 1e-3, np.random.default_rng(5))
    halves = np.array([0.024, 0.025, 0.026], np.float32)
    shapes = jax.tree_util.tree_map(
        lambda *x: np.stack(x),
        *[
            T.Shape(parts=(T.make_primitive("box", (h, h, h)),), body_id=cube.body_id, root_id=cube.root_id)
            for h in halves
        ],
    )
    args = [jnp.asarray(getattr(d, f), jnp.float32) for f in ("xpos", "xmat", "cvel", "subtree_com")]
    fn = jax.jit(jax.vmap(lambda sh: T.simulate_tactile(samples, sh, *args, cfg)[1]))
    r = np.asarray(fn(shapes))
    assert r[0, 3] < r[1, 3] < r[2, 3]  # bigger cube presses more
    _, r1 = T.simulate_tactile(samples, cube, *args, cfg)
    np.testing.assert_allclose(r[1], np.asarray(r1), rtol=1e-5)


def test_resting_contact_in_mujoco_reads_nonzero():
    """A cube dropped onto a fixed palm and left to settle (MuJoCo physics): the band makes the
    resting contact read, the force on the hand points down, and the cube at rest adds no damping."""
    import re  # pylint: disable=import-outside-toplevel

    from tactile_test_scene import HAND_XML  # pylint: disable=import-outside-toplevel

    xml = re.sub(r'<joint name="(px|pz|prot|ptilt|f1|f1tip|f2)"[^>]*/>', "", HAND_XML)
    xml = xml.replace('<body name="cube" pos="0 0 0.1">', '<body name="cube" pos="0.005 0 0.25">')
    m = mujoco.MjModel.from_xml_string(xml)
    assert m.nq == 7  # only the cube moves
    d = mujoco.MjData(m)
    for _ in range(1500):
        mujoco.mj_step(m, d)
    assert d.ncon > 0 and np.abs(d.qvel).max() < 1e-3  # settled on the palm
    samples = T.build_surface_samples(m, HAND_BODIES, spacing=0.006, max_points=None, nodes=T.tactile_node_sites(m))
    cube = T.shape_from_mujoco_geoms(m, "cube")
    cfg = T.TactileConfig(num_nodes=4, node_limit=1e3)
    contacts, r = T.simulate_tactile_from_data(samples, cube, d, cfg)
    assert -1e-4 < 0.21 + 0.025 - d.qpos[2] < cfg.band  # MuJoCo: barely inside
    assert float(r[0]) > 0.1 and np.all(np.asarray(r[1:]) == 0)
    f = np.asarray(contacts.forces)
    # mostly down; the band around the cube's bottom edges adds small sideways parts
    assert f[:, 2].sum() < 0 and np.abs(f[:, :2].sum(0)).max() < 0.1 * abs(f[:, 2].sum())
    no_damping = T.TactileConfig(num_nodes=4, node_limit=1e3, damping=0.0)
    _, r0 = T.simulate_tactile_from_data(samples, cube, d, no_damping)
    np.testing.assert_allclose(np.asarray(r), np.asarray(r0), rtol=1e-3)
