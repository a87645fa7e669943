"""The ONNX export of the policy (`python -m rgbs_jax.onnx_export`) run with onnxruntime.

    from rgbs_jax.runtime.onnx import OnnxPolicy
    policy = OnnxPolicy("policy.onnx", "calibration.json")
    out = policy.infer(rgb, joints, tactile, key)    # model units, as RuntimePolicy.infer

The model takes the sampler's noise as inputs (ONNX has no keyed random numbers); `infer` draws it
on the host from the threefry key (`sampler_noise`: the jax.export'd key -> noise function stored
in the model's metadata, so the same key gives the jax.export artifact's actions), or takes
`noise=` given. Needs onnxruntime, and jax on the host CPU for drawing from a key.
"""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Mapping

import numpy as np

from rgbs_jax.inference import InferenceSettings
from rgbs_jax.runtime.policy import _check_action, _checked_inputs, _checked_key, _policy_cameras

ONNX_FORMAT = "rgbs_jax.policy_onnx"
METADATA_KEY = "rgbs_jax.manifest"


class OnnxPolicy:
    """An ONNX policy file and the cameras of its calibration.

    Args:
      path: the .onnx file. calibration: a calibration JSON path or dict (docs/deploy.md).
      providers: onnxruntime execution providers.

    Attributes:
      inference: the `InferenceSettings` the file was exported with (sampler, its steps; float32).
    """

    def __init__(self, path: str | os.PathLike, calibration, providers=("CPUExecutionProvider",)):
        try:
            import onnxruntime as ort  # pylint: disable=import-outside-toplevel
        except ImportError as e:
            raise ImportError(f"OnnxPolicy needs onnxruntime ({e}): pip install onnxruntime") from None
        self._session = ort.InferenceSession(os.fspath(path), providers=list(providers))
        meta = self._session.get_modelmeta().custom_metadata_map
        if METADATA_KEY not in meta:
            raise ValueError(
                f"{os.fspath(path)}: not an rgbs_jax ONNX policy (no {METADATA_KEY!r} metadata; has {sorted(meta)})"
            )
        self.manifest = m = json.loads(meta[METADATA_KEY])
        if m.get("format") != ONNX_FORMAT:
            raise ValueError(f"{os.fspath(path)}: format must be {ONNX_FORMAT!r}, got {m.get('format')!r}")
        self.camera_names = tuple(m["camera_names"])
        self.inference = InferenceSettings.from_policy_config_dict(m["policy_config"])  # what it was exported with
        self.noise_names = tuple(k[len("noise_") :] for k in m["inputs"] if k.startswith("noise_"))
        _, self.cameras = _policy_cameras(calibration, self.camera_names, m["image_size"], m["world_from_base"])
        self._noise_fn = None

    def sampler_noise(self, key) -> dict[str, np.ndarray]:
        """{"init", ["steps"]}: the sampler noise the jax.export artifact draws from `key`
        (uint32 (2,) threefry key data), computed on the host CPU with jax."""
        import jax  # pylint: disable=import-outside-toplevel

        key = _checked_key(key)
        if self._noise_fn is None:
            exp = jax.export.deserialize(bytearray(base64.b64decode(self.manifest["noise_fn"])))
            self._noise_fn = jax.jit(exp.call)
        with jax.default_device(jax.devices("cpu")[0]):  # exported for the CPU: drawn on the host
            return {k: np.asarray(v, np.float32) for k, v in self._noise_fn(key).items()}

    def infer(
        self, rgb, joints, tactile, key=None, *, noise: Mapping[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """`RuntimePolicy.infer` on onnxruntime: rgb uint8 (T_o, C, S, S, 3), joints (T_o, 22)
        rad, tactile (T_o, 44) N, and a key (noise drawn from it) or the noise itself ->
        {"action": (n_action_steps, 22) rad, "saliency": (T_o, C, s, s)}."""
        m = self.manifest
        feeds = {**_checked_inputs({"rgb": rgb, "joints": joints, "tactile": tactile}, m["inputs"]), **self.cameras}
        if (key is None) == (noise is None):
            raise ValueError("give either key (the noise drawn from it) or noise, not both or neither")
        if noise is None:
            noise = self.sampler_noise(key)
        if set(noise) != set(self.noise_names):
            raise ValueError(f"noise must have the entries {list(self.noise_names)}, got {sorted(noise)}")
        for k in self.noise_names:
            a = np.asarray(noise[k], np.float32)
            want = tuple(m["inputs"][f"noise_{k}"]["shape"])
            if a.shape != want:
                raise ValueError(f"noise[{k!r}] must have shape {want}, got {a.shape}")
            feeds[f"noise_{k}"] = a
        action, saliency = self._session.run(["action", "saliency"], feeds)
        _check_action(action)
        return {"action": action, "saliency": saliency}
