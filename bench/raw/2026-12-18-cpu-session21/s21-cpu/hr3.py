import time, threading, numpy as np, mujoco, warp as wp
from rgbs_jax.sim.env import make_env
from rgbs_jax.sim import crender
from mujoco.mjx.third_party import mujoco_warp as mjw
W, S = 16, 64
env = make_env("pick_place", num_worlds=1, image_size=S, tactile=False, render=False, physics="mujoco")
m = env.mj_model; d = mujoco.MjData(m); mujoco.mj_forward(m, d)
def sh(k): return np.asarray(getattr(d, k), np.float32).reshape((-1, 3, 3) if "xmat" in k else (-1, 3))
arrs = [np.broadcast_to(sh(k), (W,) + sh(k).shape).copy() for k, _ in crender.POSE_FIELDS]
kw = dict(cam_res=(S, S), render_rgb=True, render_depth=False, use_textures=True, use_shadows=False, enabled_geom_groups=[0, 1, 2])
hr = crender.HostRenderer(m, W, threads=2, **kw)
log = []
orig = mjw.render
def timed(*a, **k):
    t0 = time.perf_counter(); c0 = time.thread_time(); r = orig(*a, **k); log.append((threading.get_ident(), t0, time.perf_counter(), time.thread_time() - c0)); return r
crender.mjw.render = timed
for _ in range(5): hr.host_render(*arrs)
# GIL check: a pure-Python spinner on the main thread while rendering in workers
for i in range(0, len(log), 2):
    (a, s1, e1, c1), (b, s2, e2, c2) = log[i], log[i+1]
    ov = max(0, min(e1, e2) - max(s1, s2))
    print(f"call {i//2}: chunk A {e1-s1:.3f}s (thread cpu {c1:.3f}), chunk B {e2-s2:.3f}s (cpu {c2:.3f}), overlap {ov:.3f}s")
