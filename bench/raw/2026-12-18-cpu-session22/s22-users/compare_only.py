"""The comparison half of onnx_check.py on an existing ONNX file (e.g. the MaxPool-patched probe)."""
import pathlib, sys
sys.path.insert(0, "tests/runtime")
import jax, numpy as np
import conftest as C
out = pathlib.Path(sys.argv[1]); onnx_file = sys.argv[2]
v = C._build(out / "rebuild")
from rgbs_jax.runtime import RuntimePolicy
from rgbs_jax.runtime.onnx import OnnxPolicy
from test_runtime_roundtrip import _calibration_from_sim, _sim_scene
cams, _ = _sim_scene(v, [v.home])
calib = _calibration_from_sim(cams)
op = OnnxPolicy(onnx_file, calib)
rt = RuntimePolicy(v.path, calib, saliency_width="constant", streaming=False)
rs = np.random.default_rng(0); T = v.config.obs_horizon
q = (v.home + rs.normal(0, 0.05, (T, 22))).astype(np.float32)
tac = np.zeros((T, 44), np.float32); tac[:, :32] = rs.uniform(0.2, 3.0, (T, 32))
rgb = rs.integers(0, 256, (T, 2, C.RENDER_SIZE, C.RENDER_SIZE, 3), dtype=np.uint8)
for seed in (0, 1):
    key = np.asarray(jax.random.key_data(jax.random.key(seed, impl="threefry2x32")))
    w = rt.infer(rgb, q, tac, key); g = op.infer(rgb, q, tac, key)
    print("seed", seed, "max|d action| rad", float(np.abs(g["action"] - w["action"]).max()),
          "max|d saliency|", float(np.abs(g["saliency"] - w["saliency"]).max()), "sal max", float(w["saliency"].max()),
          "action max", float(np.abs(w["action"]).max()), flush=True)
