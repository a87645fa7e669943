"""Per-request latency: in-process RuntimePolicy.act vs the same through the websocket server
(loopback), and per-chunk time of RuntimePolicy.infer (jax.export) vs OnnxPolicy.infer
(onnxruntime), measured in one process (ratios are what counts on the loaded 2-core CPU).

    PYTHONPATH=<onnx tooling>:$PWD python bench/raw/2026-12-18-cpu-session21/s21-server/bench_serve_onnx.py \
        POLICY.rgbs [POLICY.onnx] [--iters 30]

The artifact is the runtime tests' tiny policy (tests/runtime/conftest.py: tiny DP rgbs, DDIM 3
steps, 67 px renders, 2 cameras at 268x201 native)."""
import statistics, sys, threading, time
sys.path.insert(0, "tests/runtime")
import numpy as np
from test_runtime_roundtrip import _calibration_from_sim, _leap_by_name, NATIVE_H, NATIVE_W
import conftest as C

import argparse
ap = argparse.ArgumentParser()
ap.add_argument("rgbs"); ap.add_argument("onnx", nargs="?"); ap.add_argument("--iters", type=int, default=30)
a = ap.parse_args()
rgbs_path, onnx_path, iters = a.rgbs, a.onnx, a.iters
from rgbs_jax.runtime import RuntimePolicy
from rgbs_jax.runtime.client import PolicyClient
from rgbs_jax.runtime.serve import PolicyServer
from rgbs_jax.saliency.camera import CameraParams
import jax
K = np.array([[60.0, 0, 33], [0, 60.0, 33], [0, 0, 1]]); R = np.eye(3); t = np.array([0, 0, 1.0])
cams = CameraParams(np.stack([K, K]), np.stack([R, R]), np.stack([t, t]))
calib = _calibration_from_sim(cams)
policy = RuntimePolicy(rgbs_path, calib, arm_unit="deg", streaming=False)
rs = np.random.default_rng(0)
from rgbs_jax.sim.model import home_qpos, load_model
from envs.tasks import get_task
home = home_qpos(load_model(get_task("pick_place")))[:22]
obs = {"images": {n: rs.integers(0, 256, (NATIVE_H, NATIVE_W, 3), dtype=np.uint8) for n in ("front", "side")},
       "arm": np.rad2deg(home[:6]), "hand": _leap_by_name(home[6:]), "tactile": rs.uniform(0, 2, 44), "timestamp": 0.0}

def med(f):
    f(); f()
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter(); f(); ts.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(ts)

local = policy.session()
server = PolicyServer(policy, "127.0.0.1", 0)
th = threading.Thread(target=server.serve_forever, daemon=True); th.start(); server.started.wait(60)
client = PolicyClient(f"127.0.0.1:{server.port}")
res = {}
for rep in range(2):  # interleaved twice against drift of the machine's load
    res.setdefault("in_process_act_ms", []).append(med(lambda: local.act(obs)))
    res.setdefault("served_act_ms", []).append(med(lambda: client.infer(obs)))
    res.setdefault("server_side_infer_ms", []).append(client.infer(obs)["server_timing"]["infer_ms"])
if onnx_path:
    from rgbs_jax.runtime.onnx import OnnxPolicy
    op = OnnxPolicy(onnx_path, calib)
    T = policy.obs_horizon
    rgb = rs.integers(0, 256, (T, 2, C.RENDER_SIZE, C.RENDER_SIZE, 3), dtype=np.uint8)
    q = np.tile(home, (T, 1)).astype(np.float32); tac = rs.uniform(0, 2, (T, 44)).astype(np.float32)
    key = np.array([0, 1], np.uint32)
    noise = op.sampler_noise(key)
    for rep in range(2):
        res.setdefault("jax_export_infer_ms", []).append(med(lambda: policy.infer(rgb, q, tac, key)))
        res.setdefault("onnx_infer_given_noise_ms", []).append(med(lambda: op.infer(rgb, q, tac, noise=noise)))
        res.setdefault("onnx_infer_key_ms", []).append(med(lambda: op.infer(rgb, q, tac, key)))
        res.setdefault("noise_draw_ms", []).append(med(lambda: op.sampler_noise(key)))
    d = np.abs(op.infer(rgb, q, tac, key)["action"] - policy.infer(rgb, q, tac, key)["action"]).max()
    res["max_abs_action_diff_rad"] = float(d)
client.close(); server.shutdown()
print(f"jax {jax.__version__}, backend {jax.default_backend()}, median of {iters} (two interleaved repeats)")
for k, v in res.items():
    print(f"  {k:28s} {v}")
