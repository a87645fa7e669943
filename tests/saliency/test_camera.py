"""Camera model: intrinsics conventions and the MuJoCo -> OpenCV extrinsics, against MuJoCo itself."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from rgbs_jax.saliency import (
    CameraParams,
    centre_crop_box,
    crop_resize_intrinsics,
    intrinsics_from_fovy,
    intrinsics_matrix,
    mujoco_camera_params,
    opencv_extrinsics_from_mujoco,
    project_points,
    realsense_intrinsics,
)


def test_intrinsics_from_fovy_hand_values():
    # fovy 90 deg: tan(45) = 1, f = H / 2.
    K = np.asarray(intrinsics_from_fovy(90.0, 4, 2))
    np.testing.assert_allclose(K, [[1.0, 0, 1.5], [0, 1.0, 0.5], [0, 0, 1]], atol=1e-6)
    K = np.asarray(intrinsics_from_fovy(60.0, 224, 224))
    f = 112.0 / math.tan(math.radians(30.0))
    np.testing.assert_allclose(K, [[f, 0, 111.5], [0, f, 111.5], [0, 0, 1]], rtol=1e-6)


@pytest.mark.parametrize("bad", [0.0, 180.0, -5.0, float("nan")])
def test_intrinsics_from_fovy_rejects_bad_fovy(bad):
    with pytest.raises(ValueError, match="fovy_deg"):
        intrinsics_from_fovy(bad, 8, 8)


def test_intrinsics_rejects_bad_sizes():
    with pytest.raises(ValueError, match="width"):
        intrinsics_from_fovy(45.0, 0, 8)
    with pytest.raises(TypeError, match="height"):
        intrinsics_from_fovy(45.0, 8, 8.0)
    with pytest.raises(ValueError, match="fx"):
        intrinsics_matrix(-1.0, 1.0, 0.0, 0.0)


def test_intrinsics_matrix_batched():
    K = intrinsics_matrix(jnp.array([1.0, 2.0]), 3.0, 4.0, 5.0)
    assert K.shape == (2, 3, 3)
    np.testing.assert_allclose(K[1], [[2, 0, 4], [0, 3, 5], [0, 0, 1]])


def _tiny_model(cam_xml, extra_geoms="", width=64, height=48):
    xml = f"""
    <mujoco>
      <visual><global offwidth="{width}" offheight="{height}"/></visual>
      <worldbody>
        <light pos="0 0 3"/>
        {extra_geoms}
        {cam_xml}
      </worldbody>
    </mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


def test_intrinsics_match_mujoco_warp_rays():
    """Every pixel's ray from MuJoCo Warp's renderer projects back onto that pixel's centre."""
    mjw = pytest.importorskip("mujoco.mjx.third_party.mujoco_warp")
    width, height, fovy = 7, 5, 50.0
    m, _ = _tiny_model(
        f'<camera name="c" pos="0 0 0" fovy="{fovy}"/>', '<geom type="sphere" size="0.1" pos="0 0 -1"/>', width, height
    )
    rc = mjw.create_render_context(m, nworld=1, cam_res=(width, height), render_rgb=True, render_depth=False)
    rays = rc.ray.numpy()[: width * height].reshape(height, width, 3)  # MuJoCo camera frame
    rays_cv = rays * np.array([1.0, -1.0, -1.0])  # into OpenCV's camera frame
    K = intrinsics_from_fovy(fovy, width, height)
    uv, _, valid = project_points(rays_cv.reshape(-1, 3), K, jnp.eye(3), jnp.zeros(3), height=height, width=width)
    py, px = np.mgrid[0:height, 0:width]
    expected = np.stack([px, py], axis=-1).reshape(-1, 2)
    np.testing.assert_allclose(np.asarray(uv), expected, atol=2e-4)
    assert bool(np.all(valid))


def test_realsense_intrinsics():
    K = np.asarray(realsense_intrinsics(640, 480, ppx=321.2, ppy=238.9, fx=615.0, fy=614.5))
    np.testing.assert_allclose(K, [[615.0, 0, 321.2], [0, 614.5, 238.9], [0, 0, 1]], rtol=1e-6)
    with pytest.raises(ValueError, match="ppx"):
        realsense_intrinsics(640, 480, ppx=700.0, ppy=240.0, fx=600.0, fy=600.0)
    with pytest.raises(ValueError, match="fy"):
        realsense_intrinsics(640, 480, ppx=320.0, ppy=240.0, fx=600.0, fy=0.0)


def test_crop_resize_d435_hand_values():
    # Principal point at the exact centre stays at the exact centre of the 224 x 224 output.
    K = realsense_intrinsics(640, 480, ppx=319.5, ppy=239.5, fx=600.0, fy=610.0)
    assert centre_crop_box(640, 480) == (80, 0, 480, 480)
    K2 = np.asarray(crop_resize_intrinsics(K, width=640, height=480, out_width=224, out_height=224))
    s = 224.0 / 480.0
    np.testing.assert_allclose(K2, [[600 * s, 0, 111.5], [0, 610 * s, 111.5], [0, 0, 1]], rtol=1e-6)
    # An off-centre principal point: crop shifts it by x0 = 80, then u' = s (u + 0.5) - 0.5.
    K = realsense_intrinsics(640, 480, ppx=330.0, ppy=230.0, fx=600.0, fy=600.0)
    K2 = np.asarray(crop_resize_intrinsics(K, width=640, height=480, out_width=224, out_height=224))
    np.testing.assert_allclose(K2[0, 2], s * (330.0 - 80 + 0.5) - 0.5, rtol=1e-6)
    np.testing.assert_allclose(K2[1, 2], s * (230.0 + 0.5) - 0.5, rtol=1e-6)
    with pytest.raises(ValueError, match="crop"):
        crop_resize_intrinsics(K, width=640, height=480, out_width=224, out_height=224, crop=(200, 0, 480, 480))


def test_crop_resize_matches_an_actual_image_resize():
    """A blob drawn at a projected point stays at the projected point after crop + jax.image.resize."""
    width, height, out = 64, 48, 28
    K = realsense_intrinsics(width, height, ppx=33.3, ppy=22.1, fx=50.0, fy=52.0)
    point = np.array([[0.1, -0.05, 1.0]], np.float32)
    uv, _, _ = project_points(point, K, jnp.eye(3), jnp.zeros(3), height=height, width=width)
    u0, v0 = np.asarray(uv[0])
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    blob = np.exp(-((xx - u0) ** 2 + (yy - v0) ** 2) / (2 * 3.0**2))
    x0, y0, cw, ch = centre_crop_box(width, height)
    crop = blob[y0 : y0 + ch, x0 : x0 + cw]
    small = np.asarray(jax.image.resize(jnp.asarray(crop), (out, out), "linear"))
    yy, xx = np.mgrid[0:out, 0:out]
    centroid = np.array([(small * xx).sum(), (small * yy).sum()]) / small.sum()
    K2 = crop_resize_intrinsics(K, width=width, height=height, out_width=out, out_height=out)
    uv2, _, valid = project_points(point, K2, jnp.eye(3), jnp.zeros(3), height=out, width=out)
    assert bool(valid[0])
    np.testing.assert_allclose(np.asarray(uv2[0]), centroid, atol=0.03)


def test_opencv_extrinsics_hand_cases():
    # MuJoCo camera at the origin with identity orientation looks down world -z, +y up.
    R, t = opencv_extrinsics_from_mujoco(jnp.zeros(3), jnp.eye(3))
    np.testing.assert_allclose(R, np.diag([1.0, -1.0, -1.0]), atol=1e-7)
    np.testing.assert_allclose(t, 0.0, atol=1e-7)
    x = R @ jnp.array([0.2, 0.3, -2.0]) + t
    np.testing.assert_allclose(x, [0.2, -0.3, 2.0], atol=1e-6)  # right, up -> y < 0, in front
    # Camera at (1, 2, 3), rotated +90 deg about world z: camera x = world y, camera y = -world x.
    xmat = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # columns = cam axes
    R, t = opencv_extrinsics_from_mujoco(jnp.array([1.0, 2.0, 3.0]), jnp.asarray(xmat).reshape(9))
    p = jnp.array([1.0, 2.5, 1.0])  # 0.5 along camera x (right), 2 below the camera (in front)
    np.testing.assert_allclose(R @ p + t, [0.5, 0.0, 2.0], atol=1e-6)
    p = jnp.array([0.7, 2.0, 2.0])  # -0.3 world x = +0.3 camera y (MuJoCo up) -> OpenCV y = -0.3
    np.testing.assert_allclose(R @ p + t, [0.0, -0.3, 1.0], atol=1e-6)
    with pytest.raises(ValueError, match="cam_xmat"):
        opencv_extrinsics_from_mujoco(jnp.zeros(3), jnp.zeros((3, 4)))


def test_opencv_extrinsics_vmap_matches_loop():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(5, 3, 3)))
    pos = rng.normal(size=(5, 3))
    R, t = jax.vmap(opencv_extrinsics_from_mujoco)(pos, q)
    Rb, tb = opencv_extrinsics_from_mujoco(pos, q)
    for i in range(5):
        Ri, ti = opencv_extrinsics_from_mujoco(pos[i], q[i])
        np.testing.assert_allclose(R[i], Ri, atol=1e-6)
        np.testing.assert_allclose(Rb[i], Ri, atol=1e-6)
        np.testing.assert_allclose(t[i], ti, atol=1e-6)
        np.testing.assert_allclose(Ri @ pos[i] + ti, 0.0, atol=1e-5)  # camera centre -> origin


def test_mujoco_targetbody_camera_maps_target_to_image_centre():
    """MuJoCo itself poses the camera (mode=targetbody); the target lands on the image centre."""
    width, height = 64, 48
    m, d = _tiny_model(
        '<camera name="a" mode="targetbody" target="tgt" pos="0.4 -0.7 0.5" fovy="45"/>'
        '<camera name="b" mode="targetbody" target="tgt" pos="-0.9 0.2 1.3" fovy="60"/>',
        '<body name="tgt" pos="0.1 0.05 0.02"><geom type="sphere" size="0.01"/></body>'
        '<body name="above" pos="0.1 0.05 0.22"><geom type="sphere" size="0.01"/></body>',
        width,
        height,
    )
    cams = mujoco_camera_params(d.cam_xpos, d.cam_xmat, m.cam_fovy, width=width, height=height)
    assert cams.K.shape == (2, 3, 3) and cams.R.shape == (2, 3, 3) and cams.t.shape == (2, 3)
    tgt = d.xpos[m.body("tgt").id][None]
    above = d.xpos[m.body("above").id][None]
    uv, depth, valid = project_points(tgt, cams.K, cams.R, cams.t, height=height, width=width)
    np.testing.assert_allclose(np.asarray(uv[:, 0]), [[31.5, 23.5]] * 2, atol=1e-3)
    assert bool(np.all(valid)) and bool(np.all(depth > 0))
    np.testing.assert_allclose(np.asarray(depth[:, 0]), np.linalg.norm(d.cam_xpos - tgt, axis=-1), rtol=1e-5)
    # A point above the target (world +z, the targetbody camera keeps world-up up) is higher up.
    uv_up, _, _ = project_points(above, cams.K, cams.R, cams.t, height=height, width=width)
    assert bool(np.all(uv_up[:, 0, 1] < 23.5 - 1.0))


def test_projection_matches_mujoco_warp_rendered_sphere():
    """A sphere's rendered silhouette is centred on its projected centre (rendered by MuJoCo Warp)."""
    mjw = pytest.importorskip("mujoco.mjx.third_party.mujoco_warp")
    wp = pytest.importorskip("warp")
    width, height = 160, 120
    m, d = _tiny_model(
        '<camera name="c" pos="0.3 -0.8 0.6" xyaxes="0.9 0.3 0 -0.1 0.3 0.9" fovy="40"/>',
        '<geom name="s1" type="sphere" size="0.04" pos="0.15 0.1 0.05"/>'
        '<geom name="s2" type="sphere" size="0.04" pos="0.0 0.0 0.3"/>'
        '<geom name="s3" type="sphere" size="0.03" pos="0.35 0.0 0.25"/>',
        width,
        height,
    )
    mw = mjw.put_model(m)
    dw = mjw.put_data(m, d, nworld=1)
    rc = mjw.create_render_context(
        m, nworld=1, cam_res=(width, height), render_rgb=True, render_depth=False, render_seg=True
    )
    mjw.render(mw, dw, rc)
    seg = wp.zeros((1, height, width), dtype=wp.vec2i)
    mjw.get_segmentation(rc, 0, seg)
    geom_id = seg.numpy()[0, ..., 0]  # (H, W), row 0 = top
    cam = mujoco_camera_params(d.cam_xpos[0], d.cam_xmat[0], m.cam_fovy[0], width=width, height=height)
    uv, _, valid = project_points(d.geom_xpos, cam.K, cam.R, cam.t, height=height, width=width)
    assert bool(np.all(valid))
    for g in range(3):
        ys, xs = np.nonzero(geom_id == g)
        assert xs.size > 100, f"sphere {g} barely visible ({xs.size} px)"
        # Perspective shifts a sphere's silhouette centroid off its projected centre by ~(r/z)^2:
        # well below 0.25 px here; a half-pixel convention error would be 0.5 px.
        np.testing.assert_allclose([xs.mean(), ys.mean()], np.asarray(uv[g]), atol=0.25)


def test_make_camera_params_validates_calibration():
    from rgbs_jax.saliency import make_camera_params, stack_cameras

    K = intrinsics_from_fovy(45.0, 64, 48)
    R, t = opencv_extrinsics_from_mujoco(jnp.array([0.1, 0.2, 0.3]), jnp.eye(3))
    cam = make_camera_params(K, R, t)
    assert isinstance(cam, CameraParams) and cam.K.dtype == jnp.float32
    both = stack_cameras([cam, cam])
    assert both.K.shape == (2, 3, 3) and both.t.shape == (2, 3)
    make_camera_params(both.K, both.R, both.t)
    with pytest.raises(ValueError, match="rotation"):
        make_camera_params(K, 2.0 * np.eye(3), t)
    with pytest.raises(ValueError, match="rotation"):
        make_camera_params(K, np.diag([1.0, 1.0, -1.0]), t)  # a reflection
    with pytest.raises(ValueError, match="non-finite"):
        make_camera_params(K, R, [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="K must be"):
        make_camera_params(np.ones((3, 3)), R, t)
    with pytest.raises(ValueError, match="focal"):
        make_camera_params(np.diag([-1.0, 1.0, 1.0]), R, t)
    with pytest.raises(ValueError, match="leading"):
        make_camera_params(both.K, R, t)
