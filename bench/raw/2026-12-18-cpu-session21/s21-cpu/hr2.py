import time, numpy as np, mujoco
from rgbs_jax.sim.env import make_env
from rgbs_jax.sim.crender import HostRenderer, POSE_FIELDS
W, S = 16, 64
env = make_env("pick_place", num_worlds=1, image_size=S, tactile=False, render=False, physics="mujoco")
m = env.mj_model; d = mujoco.MjData(m); mujoco.mj_forward(m, d)
arrs = [np.broadcast_to(np.asarray(getattr(d, k), np.float32).reshape((-1, 3, 3) if "xmat" in k else (-1, 3)), (W,) + np.asarray(getattr(d, k)).reshape((-1, 3, 3) if "xmat" in k else (-1, 3)).shape).copy() for k, _ in POSE_FIELDS]
kw = dict(cam_res=(S, S), render_rgb=True, render_depth=False, use_textures=True, use_shadows=False, enabled_geom_groups=[0, 1, 2])
hrs = {th: HostRenderer(m, W, threads=th, **kw) for th in (1, 2)}
for rep in range(3):
    for th, hr in hrs.items():
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(3): hr.host_render(*arrs)
        w, c = time.perf_counter() - w0, time.process_time() - c0
        print(f"threads={th}: wall {w/3*1e3:.1f} ms/call, cpu {c/3*1e3:.1f} ms/call, cpu/wall {c/w:.2f}", flush=True)
