"""Per-world sampling keys (jax.vmap of the policy over worlds, batch 1 inside) vs one key for the
batch: the DP chunk prediction of the CPU preset's policy (64 px, tiny ResNet, U-Net 64-128-256,
DDIM 10), W worlds, T_o = 2; both jitted, compiled first, then timed alternately."""
import sys, time
import jax, jax.numpy as jnp, numpy as np
from rgbs_jax.config import load_config
from rgbs_jax.policy import Policy
from rgbs_jax.models.fusion import example_obs

W = int(sys.argv[1]) if len(sys.argv) > 1 else 8
cfg = load_config("cpu", None, [])
pc = cfg.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps)
pol = Policy(pc)
ex = example_obs(pc.fusion, 1, pc.obs_horizon)
ex["proprio"] = jnp.zeros((1, pc.obs_horizon, 22)); ex["tactile"] = jnp.zeros((1, pc.obs_horizon, 44))
v = pol.init(jax.random.PRNGKey(0), ex)
obs = {k: jnp.broadcast_to(x, (W,) + x.shape[1:]) + 0.0 for k, x in ex.items()}
key = jax.random.PRNGKey(1)
batched = jax.jit(lambda v, o, k: pol.predict_action_chunk(v, o, k))
def one(v, o, k):
    return pol.predict_action_chunk(v, jax.tree_util.tree_map(lambda x: x[None], o), k)[0]
per_world = jax.jit(lambda v, o, k: jax.vmap(one, in_axes=(None, 0, 0))(v, o, jax.vmap(lambda i: jax.random.fold_in(k, i))(jnp.arange(W))))
for f in (batched, per_world):
    f(v, obs, key).block_until_ready()
tb, tp = [], []
for _ in range(5):
    for f, acc in ((batched, tb), (per_world, tp)):
        t0 = time.perf_counter(); f(v, obs, key).block_until_ready(); acc.append(time.perf_counter() - t0)
print(f"W={W} batched one key: median {np.median(tb)*1e3:.1f} ms  per-world keys (vmap): median {np.median(tp)*1e3:.1f} ms  ratio {np.median(tp)/np.median(tb):.2f}  (runs {['%.0f' % (x*1e3) for x in tb]} / {['%.0f' % (x*1e3) for x in tp]})")
