"""SDFs vs brute-force NumPy references and vs MuJoCo's own mj_geomDistance."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from tactile_test_scene import rng_for

from rgbs_jax.tactile import sdf

# ---------------------------------------------------------------------------------------------
# independent NumPy references: dense parametric surface samples + inside tests


def _grid(a, b, step):
    return np.arange(a, b + step / 2, step)


def _ref_surface(kind, size, step=4e-4):
    if kind == "sphere":
        th = _grid(0, np.pi, step / size[0])
        ph = _grid(0, 2 * np.pi, step / size[0])
        t, p = np.meshgrid(th, ph)
        return size[0] * np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    if kind in ("capsule", "cylinder"):
        r, h = size[0], size[1]
        ph = _grid(0, 2 * np.pi, step / r)
        z = _grid(-h, h, step)
        pp, zz = np.meshgrid(ph, z)
        side = np.stack([r * np.cos(pp), r * np.sin(pp), zz], -1).reshape(-1, 3)
        if kind == "capsule":
            th = _grid(0, np.pi / 2, step / r)
            t, p = np.meshgrid(th, ph)
            cap = r * np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
            return np.concatenate([side, cap + [0, 0, h], cap * [1, 1, -1] - [0, 0, h]])
        rr, pp = np.meshgrid(_grid(0, r, step), ph)
        disk = np.stack([rr * np.cos(pp), rr * np.sin(pp), 0 * rr], -1).reshape(-1, 3)
        return np.concatenate([side, disk + [0, 0, h], disk - [0, 0, h]])
    if kind == "box":
        faces = []
        for ax in range(3):
            a, b = [k for k in range(3) if k != ax]
            ga, gb = np.meshgrid(_grid(-size[a], size[a], step), _grid(-size[b], size[b], step))
            for sgn in (-1, 1):
                f = np.zeros(ga.shape + (3,))
                f[..., a], f[..., b], f[..., ax] = ga, gb, sgn * size[ax]
                faces.append(f.reshape(-1, 3))
        return np.concatenate(faces)
    raise ValueError(kind)


def _ref_inside(kind, size, p):
    if kind == "sphere":
        return np.linalg.norm(p, axis=-1) < size[0]
    rho = np.linalg.norm(p[:, :2], axis=-1)
    if kind == "cylinder":
        return (rho < size[0]) & (np.abs(p[:, 2]) < size[1])
    if kind == "capsule":
        h = size[1]
        return (
            ((rho < size[0]) & (np.abs(p[:, 2]) <= h))
            | (np.linalg.norm(p - [0, 0, h], axis=-1) < size[0])
            | (np.linalg.norm(p + [0, 0, h], axis=-1) < size[0])
        )
    return np.all(np.abs(p) < size, axis=-1)


def _ref_sdf(kind, size, p):
    surf = _ref_surface(kind, size)
    d = np.sqrt(((p[:, None, :] - surf[None]) ** 2).sum(-1)).min(1)
    return np.where(_ref_inside(kind, size, p), -d, d)


CASES = [("sphere", (0.02,)), ("capsule", (0.01, 0.02)), ("cylinder", (0.015, 0.02)), ("box", (0.03, 0.02, 0.01))]


def _fn(kind, size):
    return lambda p: sdf.primitive_sdf(p, sdf.make_primitive(kind, size))


@pytest.mark.parametrize("kind,size", CASES)
def test_primitive_vs_bruteforce(kind, size):
    rng = rng_for(f"primitive_vs_bruteforce {kind} {size}")
    p = rng.uniform(-0.045, 0.045, size=(150, 3)) * rng.uniform(0.2, 1.0, size=(150, 1))
    d, n = jax.jit(_fn(kind, size))(jnp.asarray(p, jnp.float32))
    ref = _ref_sdf(kind, np.asarray(size), p)
    assert np.abs(np.asarray(d) - ref).max() < 4e-4  # grid step of the reference
    assert np.sum(ref < 0) > 5 and np.sum(ref > 0) > 5  # both signs exercised
    np.testing.assert_allclose(np.linalg.norm(np.asarray(n), axis=-1), 1.0, atol=1e-5)


@pytest.mark.parametrize("kind,size", CASES)
def test_normal_is_gradient(kind, size):
    f = _fn(kind, size)
    p = jnp.asarray(rng_for(f"normal_is_gradient {kind} {size}").uniform(-0.04, 0.04, size=(200, 3)), jnp.float32)
    g = jax.vmap(jax.grad(lambda x: f(x)[0]))(p)
    _, n = f(p)
    np.testing.assert_allclose(np.asarray(g), np.asarray(n), atol=2e-4)
    # the normal also matches a central finite difference of the distance
    eps = 1e-4
    fd = np.stack([(np.asarray(f(p + eps * e)[0]) - np.asarray(f(p - eps * e)[0])) / (2 * eps) for e in jnp.eye(3)], -1)
    # where the distance is differentiable: away from the surface, and not within eps of a medial
    # set inside (where the nearest face switches, a central difference averages two faces'
    # normals and its norm drops below 1; a wrong normal elsewhere keeps norm 1 and still fails)
    ok = (np.abs(np.asarray(f(p)[0])) > 2e-3) & (np.abs(np.linalg.norm(fd, axis=-1) - 1.0) < 1e-2)
    assert ok.sum() > 150, ok.sum()
    assert np.all(np.abs(np.where(ok[:, None], fd - np.asarray(n), 0.0)) < 5e-2)


@pytest.mark.parametrize("kind,size", CASES)
def test_singular_points_are_finite(kind, size):
    s = np.asarray(size + (0.0,) * (3 - len(size)))
    special = np.array(
        [
            [0, 0, 0],
            [0, 0, s[1] if kind != "sphere" else 0.0],
            [s[0], 0, 0],
            [0, 0, s[1] + 0.01],
            [1e-9, 0, 0],
            [0, 0, -s[1]],
            [s[0], s[1], s[2]],
        ],
        np.float32,
    )
    f = _fn(kind, size)
    d, n = f(jnp.asarray(special))
    g = jax.vmap(jax.grad(lambda x: f(x)[0]))(jnp.asarray(special))
    assert np.all(np.isfinite(np.asarray(d))) and np.all(np.isfinite(np.asarray(g)))
    np.testing.assert_allclose(np.linalg.norm(np.asarray(n), axis=-1), 1.0, atol=1e-5)


def test_analytic_values():
    d, n = sdf.sdf_box(jnp.array([[0.05, 0.0, 0.0], [0.04, 0.03, 0.0], [0.0, 0.0, 0.0]]), jnp.array([0.03, 0.02, 0.01]))
    np.testing.assert_allclose(d, [0.02, np.hypot(0.01, 0.01), -0.01], atol=1e-7)
    np.testing.assert_allclose(n[1], [np.sqrt(0.5), np.sqrt(0.5), 0.0], atol=1e-6)
    np.testing.assert_allclose(n[2], [0, 0, 1], atol=1e-7)  # nearest face of a flat box: z
    d, _ = sdf.sdf_cylinder(jnp.array([[0.03, 0.0, 0.03]]), 0.01, 0.02)
    np.testing.assert_allclose(d, [np.hypot(0.02, 0.01)], atol=1e-7)
    d, _ = sdf.sdf_capsule(jnp.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.0]]), 0.01, 0.02)
    np.testing.assert_allclose(d, [0.02, -0.01], atol=1e-7)


def test_union_of_boxes_is_min_over_parts():
    # the cross: two orthogonal bars, the second rotated 90 deg about z and lifted a little
    q90 = (np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4))
    shape = sdf.union_of_boxes(
        [[0.05, 0.01, 0.01], [0.04, 0.012, 0.01]], [((0, 0, 0), (1, 0, 0, 0)), ((0.0, 0.0, 0.002), q90)]
    )
    p = rng_for("cross").uniform(-0.06, 0.06, size=(300, 3)) * [1, 1, 0.4]
    d, n = sdf.shape_sdf(jnp.asarray(p, jnp.float32), shape)
    ref1 = _ref_sdf("box", np.array([0.05, 0.01, 0.01]), p)
    p2 = (p - [0, 0, 0.002]) @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])  # R^T (p - t)
    ref2 = _ref_sdf("box", np.array([0.04, 0.012, 0.01]), p2)
    np.testing.assert_allclose(np.asarray(d), np.minimum(ref1, ref2), atol=4e-4)
    # normal of the argmin part: for points near the second bar's y-face (world x) it is +-x
    g = jax.vmap(jax.grad(lambda x: sdf.shape_sdf(x, shape)[0]))(jnp.asarray(p, jnp.float32))
    far = np.abs(ref1 - ref2) > 1e-3
    np.testing.assert_allclose(np.asarray(g)[far], np.asarray(n)[far], atol=2e-4)


# ---------------------------------------------------------------------------------------------
# against MuJoCo: shape_from_mujoco_geoms + object_sdf == mj_geomDistance of a tiny probe sphere

PROBE_R = 5e-4
OBJ_XML = f"""
<mujoco><worldbody>
  <body name="obj" pos="0.1 0.2 0.3" quat="0.9 0.1 0.3 0.2"><freejoint/>
    <geom name="b" type="box" size="0.03 0.02 0.01" pos="0.01 0 0" quat="1 0.2 0 0"/>
    <geom name="c" type="capsule" size="0.01 0.02" pos="0 0.05 0" quat="0.7 0 0.7 0"/>
    <geom name="y" type="cylinder" size="0.015 0.02" pos="0 -0.05 0"/>
    <geom name="s" type="sphere" size="0.02" pos="0 0 0.05"/>
    <geom name="visual" type="mesh" mesh="tet" contype="0" conaffinity="0"/>
  </body>
  <body name="mesh_obj"><geom type="mesh" mesh="tet"/></body>
  <body name="probe" mocap="true">
    <geom name="probe" type="sphere" size="{PROBE_R}" contype="0" conaffinity="0"/>
  </body>
</worldbody>
<asset><mesh name="tet" vertex="0 0 0 0.01 0 0 0 0.01 0 0 0 0.01"/></asset>
</mujoco>"""


@pytest.fixture(scope="module")
def obj_scene():
    m = mujoco.MjModel.from_xml_string(OBJ_XML)
    d = mujoco.MjData(m)
    d.qpos[:3] = [0.12, 0.18, 0.31]
    d.qpos[3:7] = np.array([0.3, -0.5, 0.2, 0.7]) / np.linalg.norm([0.3, -0.5, 0.2, 0.7])
    mujoco.mj_forward(m, d)
    return m, d


def _geom_distances(m, d, points, geom_names):
    probe = m.geom("probe").id
    out = np.zeros((len(points), len(geom_names)))
    for i, c in enumerate(points):
        d.mocap_pos[0] = c
        mujoco.mj_kinematics(m, d)
        for j, g in enumerate(geom_names):
            out[i, j] = mujoco.mj_geomDistance(m, d, probe, m.geom(g).id, 1.0, None) + PROBE_R
    return out


def test_shape_from_mujoco_matches_mj_geomdistance(obj_scene):
    m, d = obj_scene
    shape = sdf.shape_from_mujoco_geoms(m, "obj")
    body = m.body("obj").id
    assert [p.kind for p in shape.parts] == ["box", "capsule", "cylinder", "sphere"]  # no visual
    assert shape.body_id == body and shape.root_id == body
    centres = d.geom_xpos[[m.geom(g).id for g in "bcys"]]
    rng = rng_for("shape_from_mujoco")
    pts = centres[rng.integers(0, 4, 160)] + rng.normal(size=(160, 3)) * 0.02
    ref = _geom_distances(m, d, pts, "bcys")
    xpos, xmat = d.xpos[body].copy(), d.xmat[body].reshape(3, 3).copy()
    dist, normal = jax.jit(sdf.object_sdf)(jnp.asarray(pts, jnp.float32), xpos, xmat, shape)
    assert np.sum(ref.min(1) < 0) > 20  # many inside points
    np.testing.assert_allclose(np.asarray(dist), ref.min(1), atol=2e-6)
    # each part alone vs its geom (exact inside too)
    p_local = (pts - xpos) @ xmat
    for j, part in enumerate(shape.parts):
        dj, _ = sdf.primitive_sdf(jnp.asarray(p_local, jnp.float32), part)
        np.testing.assert_allclose(np.asarray(dj), ref[:, j], atol=2e-6)
    # world normal: moving along it changes the distance at unit rate (outside points whose
    # nearest part is clearly nearer than the others: the union is not convex)
    ranked = np.sort(ref, axis=1)
    out = (np.asarray(dist) > 2e-3) & (ranked[:, 1] - ranked[:, 0] > 3e-3)
    d2, _ = sdf.object_sdf(jnp.asarray(pts + 1e-3 * np.asarray(normal), jnp.float32), xpos, xmat, shape)
    np.testing.assert_allclose((np.asarray(d2) - np.asarray(dist))[out], 1e-3, atol=2e-5)


def test_contact_points_lie_on_the_surface():
    # a small ball dropped onto a rotated box: MuJoCo's contact point is mid-way, so
    # sdf(contact.pos) = contact.dist / 2 (a small negative number for a resting contact)
    xml = """<mujoco><worldbody>
      <body name="obj" pos="0 0 0.05" euler="0 0 30"><geom type="box" size="0.04 0.03 0.02"/></body>
      <body name="ball" pos="0.01 0.005 0.09"><freejoint/><geom type="sphere" size="0.01"/></body>
    </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    for _ in range(400):
        mujoco.mj_step(m, d)
    assert d.ncon >= 1
    shape = sdf.shape_from_mujoco_geoms(m, "obj")
    b = m.body("obj").id
    c = d.contact[0]
    dist, normal = sdf.object_sdf(jnp.asarray(c.pos[None], jnp.float32), d.xpos[b], d.xmat[b].reshape(3, 3), shape)
    np.testing.assert_allclose(float(dist[0]), c.dist / 2, atol=2e-5)
    # MuJoCo's contact normal points from geom1 to geom2; ours is the box's outward normal
    sign = 1.0 if m.geom_bodyid[c.geom1] == b else -1.0
    np.testing.assert_allclose(np.asarray(normal[0]), sign * c.frame[:3], atol=1e-4)


def test_bad_inputs(obj_scene):
    m, _ = obj_scene
    with pytest.raises(ValueError, match="mesh_obj"):
        sdf.shape_from_mujoco_geoms(m, "mesh_obj")
    with pytest.raises(ValueError, match="nope"):
        sdf.shape_from_mujoco_geoms(m, "nope")
    with pytest.raises(ValueError, match="kind"):
        sdf.make_primitive("torus", (1.0,))
    with pytest.raises(ValueError, match="size"):
        sdf.make_primitive("box", (0.01, -0.02, 0.01))
    with pytest.raises(ValueError, match="size"):
        sdf.make_primitive("capsule", (0.01,))
    with pytest.raises(ValueError, match=r"\(B, 3\)"):
        sdf.union_of_boxes([0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="points_world"):
        sdf.object_sdf(jnp.zeros((4, 2)), jnp.zeros(3), jnp.eye(3), sdf.union_of_boxes([[0.1] * 3]))


def test_vmap_over_randomised_sizes():
    """A batch of differently sized cubes (domain randomisation) through one jit(vmap)."""
    sizes = np.array([0.02, 0.025, 0.03], np.float32)
    shapes = [sdf.union_of_boxes([[s, s, s]]) for s in sizes]
    batched = jax.tree_util.tree_map(lambda *x: np.stack(x), *shapes)
    p = jnp.array([[0.05, 0.0, 0.0], [0.0, 0.0, 0.0]])
    f = jax.jit(jax.vmap(lambda sh, pos: sdf.object_sdf(p, pos, jnp.eye(3), sh)[0]))
    d = f(batched, jnp.zeros((3, 3)))
    np.testing.assert_allclose(np.asarray(d), np.stack([0.05 - sizes, -sizes], -1), atol=1e-7)
