"""The runtime refuses bad artifacts, options and observations with messages naming the problem."""

from __future__ import annotations

import json
import math
import zipfile

import numpy as np
import pytest

from rgbs_jax.inference import InferenceSettings
from rgbs_jax.runtime import ArtifactError, CalibrationError, RuntimePolicy
from rgbs_jax.runtime import artifact as art

W, H = 96, 72


def _calibration():
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 1.5]
    e = {
        "intrinsics": {
            "width": W,
            "height": H,
            "ppx": 47.5,
            "ppy": 35.5,
            "fx": 80.0,
            "fy": 80.0,
            "model": "brown_conrady",
            "coeffs": [0, 0, 0, 0, 0],
        },
        "Tc_c2b": T.tolist(),
    }
    return {"cameras": {"front": e, "side": e}}


def _obs(**over):
    rs = np.random.default_rng(0)
    obs = {
        "images": {n: rs.integers(0, 256, (H, W, 3), dtype=np.uint8) for n in ("front", "side")},
        "arm": np.zeros(6),
        "hand": np.full(16, math.pi),
        "tactile": np.zeros(44),
    }
    obs.update(over)
    return obs


@pytest.fixture(scope="module")
def rt(exported):
    return RuntimePolicy(exported.path, _calibration())


def test_good_observation_preprocesses(rt, exported):
    # the settings the artifact was exported with, read back from its manifest (conftest: DDIM 3, float32)
    assert (
        rt.inference
        == InferenceSettings.from_policy_config_dict(exported.config.to_dict())
        == InferenceSettings(
            sampler="ddim",
            num_inference_steps=3,
            dtype="float32",
            inference_weights="dtype",
            conv1d="xla",
            hoist_conditioning=False,
        )
    )
    step = rt.preprocess(_obs())
    assert step["rgb"].shape == (2, 67, 67, 3) and step["rgb"].dtype == np.uint8
    np.testing.assert_allclose(step["joints"], 0.0, atol=1e-6)
    assert rt.tactile_node_names[0] == "index_tip_0" and len(rt.tactile_node_names) == 44


@pytest.mark.parametrize(
    "over, err, match",
    [
        (dict(arm=np.zeros(7)), ValueError, r"observation\['arm'\] must have shape \(6,\), got shape \(7,\)"),
        (dict(hand=np.zeros((16, 1))), ValueError, r"observation\['hand'\] must have shape \(16,\)"),
        (dict(tactile=np.zeros(32)), ValueError, r"observation\['tactile'\] must have shape \(44,\)"),
        (
            dict(tactile=np.r_[np.zeros(10), np.nan, np.zeros(33)]),
            ValueError,
            r"observation\['tactile'\] has a non-finite value nan at index 10",
        ),
        (
            dict(arm=np.r_[0, 0, np.inf, 0, 0, 0]),
            ValueError,
            r"observation\['arm'\] has a non-finite value inf at index 2",
        ),
        (
            dict(images={"front": np.zeros((H, W, 3), np.uint8)}),
            ValueError,
            r"must map exactly the cameras \['front', 'side'\], got \['front'\]",
        ),
        (
            dict(images={"front": np.zeros((H, W, 3), np.uint8), "side": np.zeros((W, H, 3), np.uint8)}),
            CalibrationError,
            r"camera 'side': image is 72x96 but the calibration is for 96x72",
        ),
        (
            dict(images={"front": np.zeros((H, W, 3), np.uint8), "side": np.zeros((H, W, 3), np.float32)}),
            TypeError,
            "must be a uint8",
        ),
        (
            dict(images={"front": np.zeros((H, W, 3), np.uint8), "side": np.zeros((H, W), np.uint8)}),
            ValueError,
            r"\(H, W, 3\)",
        ),
    ],
)
def test_bad_observations_refused(rt, over, err, match):
    with pytest.raises(err, match=match):
        rt.act(_obs(**over))
    assert len(rt.history) == 0  # nothing half-pushed


def test_out_of_range_joints_refused(rt):
    # the hand in sim convention (flat = 0) instead of LEAP's (flat = pi)
    with pytest.raises(
        ValueError,
        match=r"observation\['hand'\]\[\d+\] \(LEAP motor \w+\) = 0 rad is "
        r"outside the joint range .* flat hand reads pi",
    ):
        rt.act(_obs(hand=np.zeros(16)))
    arm = np.zeros(6)
    arm[2] = 30.0  # joint3 allows [-225, 11] degrees (+ 0.05 rad margin)
    with pytest.raises(
        ValueError,
        match=r"observation\['arm'\]\[2\] \(joint3\) = 30 deg is outside "
        r"the joint range \[-2\d\d(\.\d+)?, 1\d(\.\d+)?\] deg",
    ):
        rt.act(_obs(arm=arm))
    assert len(rt.history) == 0
    assert rt.joint_ranges.shape == (22, 2)


def test_missing_keys_and_bad_infer_shapes(rt):
    obs = _obs()
    del obs["hand"]
    with pytest.raises(ValueError, match=r"observation lacks \['hand'\]"):
        rt.act(obs)
    with pytest.raises(ValueError, match=r"joints must have shape \(2, 22\), got \(1, 22\)"):
        rt.infer(np.zeros((2, 2, 67, 67, 3), np.uint8), np.zeros((1, 22)), np.zeros((2, 44)), np.zeros(2, np.uint32))
    with pytest.raises(ValueError, match="key must be uint32"):
        rt.infer(np.zeros((2, 2, 67, 67, 3), np.uint8), np.zeros((2, 22)), np.zeros((2, 44)), np.zeros(2, np.int64))


def test_bad_options_refused(exported):
    with pytest.raises(ValueError, match="arm_unit must be one of"):
        RuntimePolicy(exported.path, _calibration(), arm_unit="degrees")
    with pytest.raises(ValueError, match="saliency_width must be one of"):
        RuntimePolicy(exported.path, _calibration(), saliency_width="wide")
    with pytest.raises(ValueError, match=r"n_execute must be an int in \[1, n_action_steps=4\]"):
        RuntimePolicy(exported.path, _calibration(), n_execute=5)
    bad = _calibration()
    bad["cameras"]["side"]["intrinsics"]["coeffs"] = [0.05, 0, 0, 0, 0]
    with pytest.raises(CalibrationError, match="does not undistort"):
        RuntimePolicy(exported.path, bad)


def test_corrupted_and_foreign_artifacts_refused(exported, tmp_path):
    raw = bytearray(open(exported.path, "rb").read())
    # a byte in the middle of the exported function / params data
    with zipfile.ZipFile(exported.path) as z:
        info = z.getinfo(art.function_member("constant"))
    off = info.header_offset + 30 + len(info.filename) + info.compress_size // 2
    raw[off] ^= 0x01
    bad = tmp_path / "flipped.rgbs"
    bad.write_bytes(bytes(raw))
    with pytest.raises(ArtifactError, match="flipped.rgbs"):
        RuntimePolicy(bad, _calibration())
    # a newer schema (checksum recomputed, so only the version is wrong)
    with zipfile.ZipFile(exported.path) as z:
        items = {n: z.read(n) for n in z.namelist()}
    m = json.loads(items.pop(art.MANIFEST))
    m["schema_version"] = art.SCHEMA_VERSION + 1
    m["checksum"] = art.sha256(art._canonical(m))
    newer = tmp_path / "newer.rgbs"
    with zipfile.ZipFile(newer, "w") as z:
        z.writestr(art.MANIFEST, json.dumps(m))
        for n, d in items.items():
            z.writestr(n, d)
    with pytest.raises(ArtifactError, match="schema_version=2 is not supported"):
        RuntimePolicy(newer, _calibration())


def test_tactile_range_and_offsets(exported, caplog):
    rt = RuntimePolicy(exported.path, _calibration(), tactile_max=100.0)
    with pytest.raises(ValueError, match=r"observation\['tactile'\]\[5\] \(\w+\) = -3 N is outside \[-0.5, 100\]"):
        rt.preprocess(_obs(tactile=np.r_[np.zeros(5), -3.0, np.zeros(38)]))
    with pytest.raises(ValueError, match=r"observation\['tactile'\]\[7\] .* = 1e\+06 N"):
        rt.preprocess(_obs(tactile=np.r_[np.zeros(7), 1e6, np.zeros(36)]))
    with caplog.at_level("WARNING"):
        step = rt.preprocess(_obs(tactile=np.r_[np.zeros(3), -0.2, np.ones(40)]))
    assert "1 negative readings" in caplog.text and step["tactile"][3] == 0.0 and step["tactile"][4] == 1.0
    with pytest.raises(ValueError, match="tactile_max must be a finite number >= 0"):
        RuntimePolicy(exported.path, _calibration(), tactile_max=float("nan"))


@pytest.mark.parametrize("streaming", [True, False])
def test_nan_inside_the_policy_never_reaches_the_robot(exported, streaming):
    from rgbs_jax.runtime import NonFiniteActionError

    rt = RuntimePolicy(exported.path, _calibration(), streaming=streaming)
    k = sorted(rt._weights)[0]
    w = np.array(rt._weights[k])
    w.reshape(-1)[0] = np.nan
    rt._weights = {**rt._weights, k: w}
    with pytest.raises(NonFiniteActionError, match="non-finite action .* not sent"):
        rt.act(_obs(), key=np.zeros(2, np.uint32))
    assert len(rt.queue) == 0


def test_sealed_calibration_detects_damage(tmp_path):
    from rgbs_jax.runtime import calibration as calib

    cams = calib.parse_calibration(_calibration(), ("front", "side"))
    sealed = calib.calibration_dict(cams, model="none", seal=True)
    f = tmp_path / "cal.json"
    f.write_text(json.dumps(sealed))
    assert calib.load_calibration(f, ("front", "side"))["front"].width == W
    sealed["cameras"]["side"]["intrinsics"]["fx"] += 0.5  # a plausible value, but not the sealed one
    f.write_text(json.dumps(sealed))
    with pytest.raises(CalibrationError, match=r"cal.json'.*does not match its cameras"):
        calib.load_calibration(f, ("front", "side"))
    assert calib.main(["seal", str(f)]) == 0  # re-sealing an intended edit
    assert calib.load_calibration(f, ("front", "side"))["side"].K[0, 0] == 80.5
    f.write_bytes(b"\xff\xfe{")
    with pytest.raises(CalibrationError, match="is not valid JSON"):
        calib.load_calibration(f, ("front", "side"))
