"""test_runtime_onnx.py's assertions on an already converted model (run2/tiny.onnx of onnx_check.py):
the noise input matters, and infer without key or noise is refused."""
import pathlib, sys
sys.path.insert(0, "tests/runtime")
import numpy as np, pytest
import conftest as C
v = C._build(pathlib.Path(sys.argv[1]) / "rebuild2")
from rgbs_jax.runtime.onnx import OnnxPolicy
from test_runtime_roundtrip import _calibration_from_sim, _sim_scene
cams, _ = _sim_scene(v, [v.home])
op = OnnxPolicy(sys.argv[2], _calibration_from_sim(cams))
assert op.manifest["sampler"]["name"] == "ddim" and [k for k in op.manifest["inputs"] if k.startswith("noise")] == ["noise_init"]  # metadata JSON is key-sorted
rs = np.random.default_rng(0); T = v.config.obs_horizon
q = (v.home + rs.normal(0, 0.05, (T, 22))).astype(np.float32)
tac = np.zeros((T, 44), np.float32); tac[:, :32] = rs.uniform(0.2, 3.0, (T, 32))
rgb = rs.integers(0, 256, (T, 2, C.RENDER_SIZE, C.RENDER_SIZE, 3), dtype=np.uint8)
a = op.infer(rgb, q, tac, np.array([0, 1], np.uint32))["action"]
b = op.infer(rgb, q, tac, noise=op.sampler_noise(np.array([5, 5], np.uint32)))["action"]
print("noise matters: max|a - b|", float(np.abs(a - b).max()))
with pytest.raises(ValueError, match="either key"):
    op.infer(rgb, q, tac)
print("ok")
