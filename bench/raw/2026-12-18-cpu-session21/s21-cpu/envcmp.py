import sys, time, statistics, jax, jax.numpy as jnp, numpy as np
from rgbs_jax.sim.env import make_env, rollout
from envs.robot import constants as rc
W, S, T = int(sys.argv[1]), 64, int(sys.argv[2])
res = {}
for renderer, th in (("mjx", None), ("host", 1), ("host", 2)):
    env = make_env("pick_place", num_worlds=W, image_size=S, physics="mujoco", renderer=renderer, render_threads=th)
    inits = jnp.asarray(env.task.eval_states[np.arange(W) % len(env.task.eval_states)])
    st = env.batch_reset_to(inits)
    home = env.qpos_home[:rc.NUM_JOINTS]
    pol = lambda s, t: jnp.broadcast_to(home.at[0].add(0.15 * jnp.sin(0.2 * t.astype(jnp.float32))), (W, 22))
    run = jax.jit(lambda s: rollout(env, s, pol, T)[0])
    out = run(st); jax.block_until_ready(out.data.qpos)
    ts = []
    for _ in range(3):
        w0, c0 = time.perf_counter(), time.process_time(); out = run(st); jax.block_until_ready(out.data.qpos)
        ts.append((time.perf_counter() - w0, time.process_time() - c0))
    w, c = statistics.median(t[0] for t in ts), statistics.median(t[1] for t in ts)
    res[(renderer, th)] = out.obs["rgb"]
    print(f"{renderer} threads={th}: {W*T/w:.1f} env steps/s wall, {c/(W*T)*1e3:.1f} CPU-ms per env step; rgb max diff vs mjx {float(jnp.max(jnp.abs(out.obs['rgb'] - res[('mjx', None)])))*255:.3f}/255", flush=True)
