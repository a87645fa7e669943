import sys, time, types, pathlib
sys.path.insert(0, "tests/runtime")
import jax, jax.numpy as jnp, numpy as np
import conftest as C
src = open("tests/runtime/conftest.py").read()
# the fixture's variables without its export (same seeds): replay _build up to export_policy
ns = {}
body = src[src.index("def _build"):src.index("    path = str(tmp_dir")]
exec("from __future__ import annotations\nimport jax, jax.numpy as jnp, numpy as np, types\n" + body + "    return locals()\n", ns)
v = ns["_build"](None)
from rgbs_jax.onnx_export import export_onnx
t0 = time.time()
m = export_onnx(v["pc"], v["variables"], v["normalizer"], task="pick_place", saliency_config=v["saliency"],
                image_size=C.RENDER_SIZE, camera_names=("front", "side"), kinematic_chain=v["chain"],
                out_path="/tmp/s21/server/tiny.onnx", augment=C.CROP, constant_sigma=6.0)
print("convert_s", time.time() - t0, list(m["inputs"]), flush=True)
from rgbs_jax.runtime import RuntimePolicy
from rgbs_jax.runtime.onnx import OnnxPolicy
from test_runtime_roundtrip import _calibration_from_sim, _sim_scene
ex = types.SimpleNamespace(mj_model=v["mj_model"])
cams, _ = _sim_scene(ex, [v["home"]])
calib = _calibration_from_sim(cams)
op = OnnxPolicy("/tmp/s21/server/tiny.onnx", calib)
rt = RuntimePolicy("/tmp/s21/server/policy.rgbs", calib, saliency_width="constant", streaming=False)
rs = np.random.default_rng(0); T = v["pc"].obs_horizon
q = (v["home"] + rs.normal(0, 0.05, (T, 22))).astype(np.float32)
tac = np.zeros((T, 44), np.float32); tac[:, :32] = rs.uniform(0.2, 3.0, (T, 32))
rgb = rs.integers(0, 256, (T, 2, C.RENDER_SIZE, C.RENDER_SIZE, 3), dtype=np.uint8)
for seed in (0, 1):
    key = np.asarray(jax.random.key_data(jax.random.key(seed, impl="threefry2x32")))
    w = rt.infer(rgb, q, tac, key); g = op.infer(rgb, q, tac, key)
    print("seed", seed, "max|d action| rad", float(np.abs(g["action"] - w["action"]).max()),
          "max|d saliency|", float(np.abs(g["saliency"] - w["saliency"]).max()), "sal max", float(w["saliency"].max()),
          "action max", float(np.abs(w["action"]).max()), flush=True)
