"""Calibration files: parsing, validation with clear errors, and the intrinsics they yield."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from rgbs_jax.runtime.calibration import CalibrationError, load_calibration, parse_calibration


def _rot(axis, angle):
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array(
        [
            [c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
            [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
            [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)],
        ]
    )


def _entry(angle=0.3):
    T = np.eye(4)
    T[:3, :3] = _rot([0.2, 1.0, -0.4], angle)
    T[:3, 3] = [0.1, -0.2, 0.9]
    return {
        "intrinsics": {
            "width": 640,
            "height": 480,
            "ppx": 321.5,
            "ppy": 238.25,
            "fx": 615.0,
            "fy": 614.0,
            "model": "inverse_brown_conrady",
            "coeffs": [0, 0, 0, 0, 0],
        },
        "Tc_c2b": T.tolist(),
    }


def _good():
    return {"cameras": {"front": _entry(0.3), "side": _entry(-1.1)}}


def test_parse_and_policy_camera(tmp_path):
    p = tmp_path / "calib.json"
    p.write_text(json.dumps(_good()))
    cal = load_calibration(p, ("front", "side"))
    c = cal["front"]
    assert (c.width, c.height) == (640, 480)
    np.testing.assert_allclose(c.K, [[615.0, 0, 321.5], [0, 614.0, 238.25], [0, 0, 1]])
    # 640x480 -> centre 480x480 (x0 = 80) -> 224: fx' = fx * 224/480, cx' = s (cx - 80 + .5) - .5
    wfb = np.eye(4)
    wfb[:3, 3] = [0.0, 0.0, 0.1]  # base 10 cm above the world origin
    cam = c.policy_camera(224, wfb)
    s = 224 / 480
    np.testing.assert_allclose(
        np.asarray(cam.K),
        [[615 * s, 0, s * (321.5 - 80 + 0.5) - 0.5], [0, 614 * s, s * (238.25 + 0.5) - 0.5], [0, 0, 1]],
        rtol=1e-6,
    )
    # a world point maps to the camera like the base point 10 cm lower
    x_world = np.array([0.3, 0.1, 0.5])
    x_cam_base = c.camera_from_base @ np.append(x_world - [0, 0, 0.1], 1.0)
    x_cam = np.asarray(cam.R, np.float64) @ x_world + np.asarray(cam.t, np.float64)
    np.testing.assert_allclose(x_cam, x_cam_base[:3], atol=1e-6)
    c.check_image_size((480, 640, 3))
    with pytest.raises(CalibrationError, match=r"camera 'front': image is 480x640 but the calibration is for 640x480"):
        c.check_image_size((640, 480, 3))


def _bad(mutate):
    d = _good()
    mutate(d["cameras"]["side"])
    return d


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda e: e["intrinsics"].__setitem__("fx", -1.0), r"'side': intrinsics.fx \(focal length\) must be > 0"),
        (lambda e: e["intrinsics"].__setitem__("fy", 0), r"intrinsics.fy \(focal length\) must be > 0"),
        (lambda e: e["intrinsics"].__setitem__("ppx", 700.0), "ppx must lie inside the image"),
        (lambda e: e["intrinsics"].__setitem__("width", 0), "intrinsics.width must be a positive int"),
        (lambda e: e["intrinsics"].pop("coeffs"), r"lacks fields \['coeffs'\]"),
        (lambda e: e["intrinsics"].__setitem__("coeffs", [0.1, 0, 0, 0, 0]), "does not undistort"),
        (lambda e: e["intrinsics"].__setitem__("model", "kannala_brandt4"), "intrinsics.model must be one of"),
        (lambda e: e["intrinsics"].__setitem__("fx", float("nan")), "intrinsics.fx must be finite"),
        (lambda e: e.__setitem__("Tc_c2b", (np.diag([1, 1, 1.1, 1.0])).tolist()), "not orthonormal"),
        (lambda e: e.__setitem__("Tc_c2b", (np.diag([1, 1, -1, 1.0])).tolist()), r"det = -1"),
        (lambda e: e.__setitem__("Tc_c2b", np.eye(4)[:3].tolist()), r"4x4 matrix, got shape \(3, 4\)"),
        (lambda e: e["Tc_c2b"].__setitem__(3, [0, 0, 1, 1]), r"last row must be \[0, 0, 0, 1\]"),
        (lambda e: e.pop("Tc_c2b"), "must have 'intrinsics' and 'Tc_c2b'"),
    ],
)
def test_malformed_calibrations_are_refused(mutate, match):
    with pytest.raises(CalibrationError, match=match):
        parse_calibration(_bad(mutate), ("front", "side"))


def test_missing_camera_and_bad_json(tmp_path):
    d = _good()
    del d["cameras"]["side"]
    with pytest.raises(CalibrationError, match=r"lacks cameras \['side'\]"):
        parse_calibration(d, ("front", "side"))
    p = tmp_path / "bad.json"
    p.write_text("{not json")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_calibration(p, ("front",))
    with pytest.raises(CalibrationError, match="'cameras'"):
        parse_calibration({"front": _entry()}, ("front",))


def test_good_calibration_is_not_mutated():
    d = _good()
    before = copy.deepcopy(d)
    parse_calibration(d, ("front", "side"))
    assert d == before
