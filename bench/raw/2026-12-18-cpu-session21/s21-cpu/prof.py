import sys, time, statistics, jax, jax.numpy as jnp, numpy as np
from mujoco import mjx
from rgbs_jax.sim.env import make_env
from envs.robot import constants as rc
W = int(sys.argv[1]) if len(sys.argv) > 1 else 16
S = 64
def timeit(f, *a, n=3):
    out = f(*a); jax.block_until_ready(out)
    ts = []
    for _ in range(n):
        t0 = time.perf_counter(); out = f(*a); jax.block_until_ready(out); ts.append(time.perf_counter() - t0)
    return statistics.median(ts)
env = make_env("pick_place", num_worlds=W, image_size=S, tactile=True, render=True, physics="mujoco")
inits = jnp.asarray(env.task.eval_states[np.arange(W) % len(env.task.eval_states)])
st = env.batch_reset_to(inits)
act = jnp.broadcast_to(env.qpos_home[:22], (W, 22))
ctx = env._render_ctx.pytree()
step = jax.jit(jax.vmap(env.step))
def phys(s):
    d = s.data.replace(ctrl=act[0])
    return env.cphysics.step(d, env.config.substeps)[0].qpos
physf = jax.jit(jax.vmap(phys))
refit = jax.jit(jax.vmap(lambda d: mjx.refit_bvh(env.mjx_model, d, ctx)._impl._jax_token))
def rr(d):
    d = mjx.refit_bvh(env.mjx_model, d, ctx)
    packed, _, d = mjx.render(env.mjx_model, d, ctx)
    return jnp.stack([mjx.get_rgb(ctx, c, packed) for c in range(2)])
rend = jax.jit(jax.vmap(rr))
touch = jax.jit(jax.vmap(lambda d: env.tactile(d, env.cameras)[1:]))
tstep = timeit(step, st, act)
print(f"W={W} full step {tstep*1e3:.1f} ms  ({W/tstep:.1f} env steps/s)", flush=True)
for name, f in (("physics", physf), ("refit", refit), ("refit+render", rend), ("touch+saliency", touch)):
    arg = st if name == "physics" else st.data
    t = timeit(f, arg)
    print(f"  {name:16s} {t*1e3:8.1f} ms  {100*t/tstep:5.1f} %", flush=True)
