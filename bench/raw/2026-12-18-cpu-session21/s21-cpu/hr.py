import sys, time, statistics, jax, jax.numpy as jnp, numpy as np
from mujoco import mjx
from rgbs_jax.sim.env import make_env
from rgbs_jax.sim.crender import HostRenderer
W = int(sys.argv[1]) if len(sys.argv) > 1 else 16
S = 64
def timeit(f, *a, n=5):
    out = f(*a); jax.block_until_ready(out)
    ts = []
    for _ in range(n):
        t0 = time.perf_counter(); out = f(*a); jax.block_until_ready(out); ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out
env = make_env("pick_place", num_worlds=W, image_size=S, tactile=True, render=True, physics="mujoco")
inits = jnp.asarray(env.task.eval_states[np.arange(W) % len(env.task.eval_states)])
st = env.batch_reset_to(inits)
act = jnp.broadcast_to(env.qpos_home[:22].at[0].add(0.3).at[3].add(0.3), (W, 22))
for _ in range(3): st = jax.jit(jax.vmap(env.step))(st, act)
ctx = env._render_ctx.pytree()
def rr(d):
    d = mjx.refit_bvh(env.mjx_model, d, ctx)
    packed, _, d = mjx.render(env.mjx_model, d, ctx)
    return jnp.stack([mjx.get_rgb(ctx, c, packed) for c in range(2)])
kw = dict(cam_res=(S, S), render_rgb=True, render_depth=False, use_textures=True, use_shadows=False, enabled_geom_groups=[0, 1, 2])
t0, o0 = timeit(jax.jit(jax.vmap(rr)), st.data)
print(f"W={W} mjx ffi {t0*1e3:.1f} ms", flush=True)
for th in (1, 2):
    hr = HostRenderer(env.mj_model, W, threads=th, **kw)
    t, o = timeit(jax.jit(jax.vmap(hr.render)), st.data)
    print(f"  host threads={th}: {t*1e3:.1f} ms  x{t0/t:.2f}; max |diff| {float(jnp.max(jnp.abs(o-o0)))*255:.3f}/255, frac differing {float(jnp.mean(o!=o0)):.2e}", flush=True)
