"""project_points: hand-computed cases, image borders, points behind the camera, NumPy reference."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.saliency import CameraParams, intrinsics_matrix, project_points, project_points_camera

H, W = 6, 8
K = intrinsics_matrix(10.0, 10.0, 3.5, 2.5)  # cx = (W - 1) / 2, cy = (H - 1) / 2
EYE = jnp.eye(3)
ZERO = jnp.zeros(3)


def _proj(points, K=K, R=EYE, t=ZERO):
    return project_points(jnp.asarray(points, jnp.float32), K, R, t, height=H, width=W)


def test_identity_camera_hand_values():
    uv, depth, valid = _proj([[0.0, 0.0, 1.0], [0.1, -0.2, 2.0], [0.3, 0.0, 1.5]])
    np.testing.assert_allclose(uv, [[3.5, 2.5], [4.0, 1.5], [5.5, 2.5]], atol=1e-5)
    np.testing.assert_allclose(depth, [1.0, 2.0, 1.5])
    np.testing.assert_array_equal(valid, [True, True, True])


def test_rotated_camera_90_deg_about_y():
    # R maps world x to camera z: the camera looks along world +x (R = rotation by -90 deg about y).
    R = jnp.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    t = jnp.array([0.0, 0.0, -1.0])  # camera centre at world (1, 0, 0): -R^T t = (1, 0, 0)
    uv, depth, valid = _proj([[3.0, 0.0, 0.0], [3.0, 0.1, -0.2], [0.0, 0.0, 0.0]], R=R, t=t)
    # (3, 0.1, -0.2): x_cam = (0.2, 0.1, 2) -> u = 10 * 0.1 + 3.5, v = 10 * 0.05 + 2.5.
    np.testing.assert_allclose(uv[:2], [[3.5, 2.5], [4.5, 3.0]], atol=1e-5)
    np.testing.assert_allclose(depth, [2.0, 2.0, -1.0], atol=1e-6)
    np.testing.assert_array_equal(valid, [True, True, False])  # world origin is behind


def test_behind_and_on_the_camera_plane_are_invalid_and_finite():
    pts = [[0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1e-9], [0.0, 0.0, 1e-3]]
    uv, depth, valid = _proj(pts)
    assert bool(jnp.all(jnp.isfinite(uv)))
    np.testing.assert_array_equal(valid, [False, False, False, False, True])
    np.testing.assert_allclose(depth, [-1.0, 0.0, 0.0, 1e-9, 1e-3], atol=1e-12)
    # Non-finite inputs never make uv non-finite and are never valid.
    uv, _, valid = _proj([[np.nan, 0.0, 1.0], [np.inf, 0.0, 1.0], [0.0, 0.0, np.nan]])
    assert bool(jnp.all(jnp.isfinite(uv))) and not bool(jnp.any(valid))


def test_image_borders():
    # u = -0.5 and v = -0.5 are inside; u = W - 0.5 and v = H - 0.5 are outside.
    f, z = 10.0, 1.0

    def at(u, v):
        return [(u - 3.5) / f * z, (v - 2.5) / f * z, z]

    uv, _, valid = _proj(
        [
            at(-0.5, 0.0),
            at(W - 0.5, 0.0),
            at(0.0, -0.5),
            at(0.0, H - 0.5),
            at(W - 0.5 - 1e-3, H - 0.5 - 1e-3),
            at(-0.5 - 1e-3, 0.0),
            at(-3.0, 10.0),
        ]
    )
    np.testing.assert_allclose(uv[0], [-0.5, 0.0], atol=1e-5)
    np.testing.assert_array_equal(valid, [True, False, True, False, True, False, False])


def _numpy_project(points, K, R, t, height, width):
    """Independent float64 reference: loops over cameras and points."""
    out_shape = np.broadcast_shapes(points.shape[:-2], K.shape[:-2])
    pts = np.broadcast_to(points, out_shape + points.shape[-2:])
    Ks = np.broadcast_to(K, out_shape + (3, 3))
    Rs = np.broadcast_to(R, out_shape + (3, 3))
    ts = np.broadcast_to(t, out_shape + (3,))
    uv = np.zeros(out_shape + (points.shape[-2], 2))
    depth = np.zeros(out_shape + (points.shape[-2],))
    valid = np.zeros(out_shape + (points.shape[-2],), bool)
    for idx in np.ndindex(*out_shape):
        for m in range(points.shape[-2]):
            xc = Rs[idx] @ pts[idx + (m,)] + ts[idx]
            depth[idx + (m,)] = xc[2]
            if xc[2] > 1e-6:
                p = Ks[idx] @ (xc / xc[2])
                uv[idx + (m,)] = p[:2]
                valid[idx + (m,)] = -0.5 <= p[0] < width - 0.5 and -0.5 <= p[1] < height - 0.5
    return uv, depth, valid


def _random_cameras(rng, c):
    q, _ = np.linalg.qr(rng.normal(size=(c, 3, 3)))
    q = q * np.sign(np.linalg.det(q))[:, None, None]
    centres = rng.normal(size=(c, 3)) * 0.2
    t = -np.einsum("cij,cj->ci", q, centres)
    f = rng.uniform(2.0, 5.0, size=c)
    Ks = np.stack([np.array([[fi, 0.3, 3.4], [0, fi * 1.1, 2.6], [0, 0, 1]]) for fi in f])
    return Ks, q, t


def test_matches_numpy_reference_batched_cameras():
    rng = np.random.default_rng(1)
    Ks, Rs, ts = _random_cameras(rng, 3)
    pts = rng.normal(size=(2, 1, 100, 3))  # worlds x (broadcast camera axis) x points
    uv, depth, valid = project_points(pts, Ks, Rs, ts, height=H, width=W)
    assert uv.shape == (2, 3, 100, 2) and depth.shape == valid.shape == (2, 3, 100)
    uv_ref, depth_ref, valid_ref = _numpy_project(pts, Ks, Rs, ts, H, W)
    np.testing.assert_allclose(depth, depth_ref, atol=1e-5)
    # Borderline points may differ between float32 and float64; they are few.
    assert np.mean(np.asarray(valid) == valid_ref) > 0.99
    assert valid_ref.sum() > 20 and (~valid_ref).sum() > 20
    front = depth_ref > 1e-2  # uv is defined (and compared) for every point in front
    np.testing.assert_allclose(np.asarray(uv)[front], uv_ref[front], rtol=1e-4, atol=1e-3)


def test_jit_and_vmap_over_worlds_and_cameras():
    rng = np.random.default_rng(2)
    Ks, Rs, ts = _random_cameras(rng, 2)
    pts = jnp.asarray(rng.normal(size=(4, 30, 3)), jnp.float32)
    proj = functools.partial(project_points, height=H, width=W)
    per_cam = jax.vmap(proj, in_axes=(None, 0, 0, 0))  # cameras
    per_world = jax.jit(jax.vmap(per_cam, in_axes=(0, None, None, None)))  # worlds
    uv, depth, valid = per_world(pts, Ks, Rs, ts)
    uv_b, depth_b, valid_b = project_points(pts[:, None], Ks, Rs, ts, height=H, width=W)
    assert uv.shape == (4, 2, 30, 2)
    np.testing.assert_allclose(uv, uv_b, atol=1e-5)
    np.testing.assert_array_equal(valid, valid_b)
    cam = CameraParams(jnp.asarray(Ks[0]), jnp.asarray(Rs[0]), jnp.asarray(ts[0]))
    uv_c, _, _ = project_points_camera(pts[0], cam, height=H, width=W)
    np.testing.assert_allclose(uv_c, uv_b[0, 0], atol=1e-5)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="points"):
        project_points(jnp.zeros((5, 2)), K, EYE, ZERO, height=H, width=W)
    with pytest.raises(ValueError, match="R"):
        project_points(jnp.zeros((5, 3)), K, jnp.eye(4), ZERO, height=H, width=W)
    with pytest.raises(ValueError, match="t"):
        project_points(jnp.zeros((5, 3)), K, EYE, jnp.zeros(4), height=H, width=W)
    with pytest.raises(ValueError, match="height"):
        project_points(jnp.zeros((5, 3)), K, EYE, ZERO, height=0, width=W)
