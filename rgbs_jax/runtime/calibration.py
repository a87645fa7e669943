"""Camera calibration files of the real robot: RealSense intrinsics + EasyHeC extrinsics.

File format (JSON), one entry per camera, keyed by the camera names of the artifact's manifest:

    {"cameras": {
       "front": {"intrinsics": {"width": 640, "height": 480, "ppx": 321.2, "ppy": 243.9,
                                "fx": 615.3, "fy": 615.1, "model": "inverse_brown_conrady",
                                "coeffs": [0, 0, 0, 0, 0]},
                 "Tc_c2b": [[r00, r01, r02, tx], [r10, ...], [r20, ...], [0, 0, 0, 1]]},
       "side": {...}}}

`intrinsics` are the fields of librealsense's `rs2_intrinsics` of the colour stream
(`profile.as_video_stream_profile().get_intrinsics()`); `model` is the distortion model's name.
`Tc_c2b` is EasyHeC's camera-from-base transform in the OpenCV camera frame (+z forward, +y down):
`x_cam = Tc_c2b @ [x_base, 1]`, metres. Validation refuses: missing cameras or fields, a 4x4 that
is not a rigid transform (rotation orthonormal with det +1, last row [0, 0, 0, 1]), non-positive
focal lengths, a principal point outside the image, an image size that differs from the images
received (`check_image_size`), and non-zero distortion (the runtime does not undistort; D435 colour
streams report zeros, and a model of "none" is accepted too).

A file may be sealed: `"sha256"` beside `"cameras"` holds the sha256 of the canonical JSON of the
`cameras` object (`calibration_dict(..., seal=True)`, or `python -m rgbs_jax.runtime.calibration
seal FILE` after editing by hand). A sealed file whose cameras differ from its seal (a damaged or
edited file) is refused; an unsealed one is validated field by field only, so a damaged digit that
still gives a plausible calibration cannot be detected there.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from rgbs_jax.saliency.camera import CameraParams, crop_resize_intrinsics, make_camera_params, realsense_intrinsics

DISTORTION_MODELS = ("none", "brown_conrady", "inverse_brown_conrady", "modified_brown_conrady")
_INTRINSIC_FIELDS = ("width", "height", "ppx", "ppy", "fx", "fy", "model", "coeffs")


class CalibrationError(ValueError):
    """A calibration file or entry is malformed (the message names the camera and field)."""


@dataclasses.dataclass(frozen=True)
class CameraCalibration:
    """One calibrated camera at its native resolution.

    Attributes:
      name: camera name.
      width, height: native image size (pixels).
      K: (3, 3) float64 intrinsics of the native image (pixel centres at integer coordinates).
      camera_from_base: (4, 4) float64 rigid transform, OpenCV camera frame, metres.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    camera_from_base: np.ndarray

    def check_image_size(self, image_shape: Sequence[int]) -> None:
        """Refuses an image whose (H, W) differs from the calibrated stream's."""
        h, w = int(image_shape[0]), int(image_shape[1])
        if (w, h) != (self.width, self.height):
            raise CalibrationError(
                f"camera {self.name!r}: image is {w}x{h} but the calibration is for "
                f"{self.width}x{self.height} (intrinsics width/height)"
            )

    def policy_camera(self, image_size: int, world_from_base: np.ndarray) -> CameraParams:
        """CameraParams of the centre-cropped, resized (image_size^2) image, world frame.

        Args:
          image_size: the policy's square image side (pixels).
          world_from_base: (4, 4) pose of the robot base in the model's world frame.
        """
        K = crop_resize_intrinsics(
            self.K, width=self.width, height=self.height, out_width=image_size, out_height=image_size
        )
        base_from_world = np.linalg.inv(np.asarray(world_from_base, np.float64))
        cam_from_world = self.camera_from_base @ base_from_world
        return make_camera_params(np.asarray(K, np.float64), cam_from_world[:3, :3], cam_from_world[:3, 3])


def _err(camera: str, field: str, msg: str) -> CalibrationError:
    return CalibrationError(f"calibration of camera {camera!r}: {field} {msg}")


def _number(camera: str, field: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(camera, field, f"must be a number, got {value!r}")
    if not math.isfinite(value):
        raise _err(camera, field, f"must be finite, got {value!r}")
    return float(value)


def parse_intrinsics(camera: str, d: Mapping[str, Any]) -> tuple[int, int, np.ndarray]:
    """(width, height, K (3, 3) float64) from RealSense intrinsics fields; refuses distortion."""
    if not isinstance(d, Mapping):
        raise _err(camera, "intrinsics", f"must be an object with {list(_INTRINSIC_FIELDS)}, got {d!r}")
    missing = [f for f in _INTRINSIC_FIELDS if f not in d]
    if missing:
        raise _err(camera, "intrinsics", f"lacks fields {missing} (has {sorted(d)})")
    for f in ("width", "height"):
        v = d[f]
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise _err(camera, f"intrinsics.{f}", f"must be a positive int, got {v!r}")
    w, h = d["width"], d["height"]
    vals = {f: _number(camera, f"intrinsics.{f}", d[f]) for f in ("ppx", "ppy", "fx", "fy")}
    for f in ("fx", "fy"):
        if vals[f] <= 0:
            raise _err(camera, f"intrinsics.{f}", f"(focal length) must be > 0, got {vals[f]!r}")
    model = d["model"]
    if model not in DISTORTION_MODELS:
        raise _err(camera, "intrinsics.model", f"must be one of {DISTORTION_MODELS}, got {model!r}")
    coeffs = d["coeffs"]
    if not isinstance(coeffs, (list, tuple)) or len(coeffs) != 5:
        raise _err(camera, "intrinsics.coeffs", f"must be a list of 5 numbers, got {coeffs!r}")
    c = [_number(camera, "intrinsics.coeffs", x) for x in coeffs]
    if any(x != 0.0 for x in c):
        raise _err(
            camera,
            "intrinsics.coeffs",
            f"are non-zero ({c}, model {model!r}): the runtime projects with a pinhole model "
            "and does not undistort; undistort the images and zero the coefficients, or use "
            "a stream without distortion (D435 colour reports zeros)",
        )
    try:
        K = realsense_intrinsics(w, h, vals["ppx"], vals["ppy"], vals["fx"], vals["fy"])
    except (TypeError, ValueError) as e:
        raise _err(camera, "intrinsics", str(e)) from None
    return w, h, np.asarray(K, np.float64)


def parse_extrinsics(camera: str, m, *, atol: float = 1e-4) -> np.ndarray:
    """(4, 4) float64 camera-from-base; refuses a non-rigid matrix."""
    try:
        T = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError):
        raise _err(camera, "Tc_c2b", f"must be a 4x4 matrix of numbers, got {m!r}") from None
    if T.shape != (4, 4):
        raise _err(camera, "Tc_c2b", f"must be a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise _err(camera, "Tc_c2b", f"has non-finite entries: {T.tolist()}")
    if np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > atol:
        raise _err(camera, "Tc_c2b", f"last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    ortho = float(np.abs(R @ R.T - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if ortho > atol or abs(det - 1.0) > atol:
        raise _err(
            camera,
            "Tc_c2b",
            f"rotation is not orthonormal with det +1 (max |R R^T - I| = {ortho:.3g}, det = {det:.6g}): {R.tolist()}",
        )
    return T


def parse_calibration(d: Mapping[str, Any], camera_names: Sequence[str]) -> dict[str, CameraCalibration]:
    """Validated {name: CameraCalibration} for `camera_names` from a calibration dict."""
    if not isinstance(d, Mapping) or not isinstance(d.get("cameras"), Mapping):
        raise CalibrationError(
            f"calibration must be an object with a 'cameras' object, got keys "
            f"{sorted(d) if isinstance(d, Mapping) else type(d).__name__}"
        )
    cams = d["cameras"]
    if "sha256" in d and d["sha256"] != seal_digest(cams):
        raise CalibrationError(
            f"calibration sha256 {str(d['sha256'])[:16]!r}... does not match its cameras: the "
            f"file was damaged or edited after sealing (re-seal it with `python -m "
            f"rgbs_jax.runtime.calibration seal FILE` if the edit was intended)"
        )
    missing = [n for n in camera_names if n not in cams]
    if missing:
        raise CalibrationError(
            f"calibration lacks cameras {missing}; the policy needs {list(camera_names)}, the file has {sorted(cams)}"
        )
    out = {}
    for name in camera_names:
        entry = cams[name]
        if not isinstance(entry, Mapping) or "intrinsics" not in entry or "Tc_c2b" not in entry:
            raise CalibrationError(
                f"calibration of camera {name!r} must have 'intrinsics' and "
                f"'Tc_c2b', got {sorted(entry) if isinstance(entry, Mapping) else entry!r}"
            )
        w, h, K = parse_intrinsics(name, entry["intrinsics"])
        out[name] = CameraCalibration(name, w, h, K, parse_extrinsics(name, entry["Tc_c2b"]))
    return out


def load_calibration(path: str | os.PathLike, camera_names: Sequence[str]) -> dict[str, CameraCalibration]:
    """Reads and validates a calibration JSON file (format in the module docstring)."""
    try:
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CalibrationError(f"calibration file {os.fspath(path)!r} is not valid JSON: {e}") from None
    try:
        return parse_calibration(d, camera_names)
    except CalibrationError as e:
        raise CalibrationError(f"calibration file {os.fspath(path)!r}: {e}") from None


def seal_digest(cameras: Mapping[str, Any]) -> str:
    """sha256 of the canonical JSON of a calibration's `cameras` object."""
    return hashlib.sha256(json.dumps(cameras, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def calibration_dict(
    cameras: Mapping[str, CameraCalibration], model: str = "inverse_brown_conrady", seal: bool = False
) -> dict:
    """The JSON-able file form of calibrations (inverse of `parse_calibration`), with its
    sha256 seal if `seal`."""
    out = {}
    for name, c in cameras.items():
        out[name] = {
            "intrinsics": {
                "width": c.width,
                "height": c.height,
                "ppx": float(c.K[0, 2]),
                "ppy": float(c.K[1, 2]),
                "fx": float(c.K[0, 0]),
                "fy": float(c.K[1, 1]),
                "model": model,
                "coeffs": [0.0] * 5,
            },
            "Tc_c2b": np.asarray(c.camera_from_base, np.float64).tolist(),
        }
    return {"cameras": out, "sha256": seal_digest(out)} if seal else {"cameras": out}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rgbs_jax.runtime.calibration",
        description="Validate a calibration file, or seal it (add its sha256).",
    )
    p.add_argument("command", choices=("check", "seal"))
    p.add_argument("file")
    p.add_argument("--cameras", default="front,side", help="camera names the file must hold")
    a = p.parse_args(argv)
    names = [n for n in a.cameras.split(",") if n]
    with open(a.file, encoding="utf-8") as f:
        d = json.load(f)
    if a.command == "seal":
        d = {k: v for k, v in d.items() if k != "sha256"}
    cams = load_calibration(a.file, names) if a.command == "check" else parse_calibration(d, names)
    if a.command == "seal":
        d["sha256"] = seal_digest(d["cameras"])
        tmp = f"{a.file}.tmp"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(d, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, a.file)
    print(f"{a.file}: {a.command}ed ({', '.join(f'{n} {c.width}x{c.height}' for n, c in cams.items())})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
