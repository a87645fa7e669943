import time, numpy as np, mujoco
from rgbs_jax.sim.env import make_env
from rgbs_jax.sim.crender import HostRenderer, POSE_FIELDS
W, S = 16, 64
env = make_env("pick_place", num_worlds=1, image_size=S, tactile=False, render=False, physics="mujoco")
m = env.mj_model; d = mujoco.MjData(m); d.qpos[:] = np.asarray(env.qpos_home); mujoco.mj_forward(m, d)
print("light ambient", m.light_ambient.tolist(), "specular", m.light_specular.tolist(), "geom matid", set(m.geom_matid.tolist()))
def sh(k): return np.asarray(getattr(d, k), np.float32).reshape((-1, 3, 3) if "xmat" in k else (-1, 3))
arrs = [np.broadcast_to(sh(k), (W,) + sh(k).shape).copy() for k, _ in POSE_FIELDS]
base = dict(cam_res=(S, S), render_rgb=True, render_depth=False, use_textures=True, use_shadows=False, enabled_geom_groups=[0, 1, 2])
variants = {"env's": {}, "no textures": dict(use_textures=False), "no emission": dict(enable_emission=False),
            "no per-light ambient": dict(enable_per_light_ambient=False), "no backface culling": dict(enable_backface_culling=False),
            "all four": dict(use_textures=False, enable_emission=False, enable_per_light_ambient=False, enable_backface_culling=False)}
hrs = {k: HostRenderer(m, W, threads=1, **{**base, **v}) for k, v in variants.items()}
ref = hrs["env's"].host_render(*arrs)
cpu = {k: [] for k in hrs}
for rep in range(4):
    for k, hr in hrs.items():
        c0 = time.process_time(); out = hr.host_render(*arrs); cpu[k].append(time.process_time() - c0)
        if rep == 0: print(k, "identical" if np.array_equal(out, ref) else f"DIFFERS in {np.mean(out != ref):.3%} px")
b = np.median(cpu["env's"])
for k, v in cpu.items(): print(f"{k:22s} {np.median(v)*1e3:.1f} CPU-ms / {W} worlds ({b/np.median(v):.2f}x)")
