"""Closed-loop trace of a run's policy: per-step cube position, tactile sum, success, for
the first N demo-range states (spread as evaluate does). Diagnostic only."""
import sys, json, time
import numpy as np, jax, jax.numpy as jnp
from rgbs_jax import checkpoint as ckpt
from rgbs_jax.evaluate import rollout_observation
from rgbs_jax.observation import policy_obs
from rgbs_jax.policy import Policy
from rgbs_jax.sim import make_env
from envs.tasks import get_task
from envs.tasks.base import select_eval_states, take_eval_states
from envs.tasks.pick_place import CUBE_QPOS

run_dir, n, steps, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
conds = sys.argv[5].split(",") if len(sys.argv) > 5 else ["normal"]
from rgbs_jax.evaluate import OCCLUSION_OF, NO_TOUCH_CONDITIONS
lp = ckpt.load_policy(run_dir)
cfg, ec = lp.config, lp.config.eval
task = get_task(cfg.task)
sel = select_eval_states(task, "demo_range")
idx = take_eval_states(sel, n, spread=True)
jobs = [(c, int(i)) for c in conds for i in idx]
init = np.stack([task.eval_states[i] for _, i in jobs]).astype(np.float32)
occl = np.asarray([OCCLUSION_OF[c] for c, _ in jobs], np.int32)
no_touch = np.asarray([c in NO_TOUCH_CONDITIONS for c, _ in jobs], bool)
noise = np.asarray([i for _, i in jobs], np.int32)
env = make_env(cfg.task, num_worlds=len(jobs), image_size=cfg.data.image_size, saliency_config=cfg.saliency,
               devices=jax.local_devices()[:1], physics=cfg.physics)
pc = lp.policy_config.with_sampler(ec.sampler, ec.num_inference_steps)
policy = Policy(pc)
augment = cfg.data.augment_config()
t_o, n_exec = pc.obs_horizon, pc.n_action_steps
vstep = jax.vmap(env.step)
normalizer = lp.normalizer

def run_shard(variables, init, occluded, rng, noise_id, no_touch):
    s = jax.vmap(env.reset_to)(init, occluded)
    observe = lambda s: rollout_observation(s.obs, normalizer, None, no_touch)
    hist = jax.tree_util.tree_map(lambda x: jnp.repeat(x[:, None], t_o, axis=1), observe(s))
    queue = jnp.zeros((init.shape[0], n_exec, pc.action_dim), jnp.float32)
    def one(variables, obs, key):
        o = jax.tree_util.tree_map(lambda x: x[None], obs)
        return policy.predict_action_chunk(variables, o, key)[0]
    per_world = jax.vmap(one, in_axes=(None, 0, 0))
    def step(carry, t):
        s, hist, queue, rng = carry
        hist = jax.tree_util.tree_map(lambda h, c: jnp.concatenate([h[:, 1:], c[:, None]], axis=1), hist, observe(s))
        rng, key = jax.random.split(rng)
        def plan(_):
            obs = policy_obs(hist["rgb"], hist["saliency"], hist["proprio"], hist["tactile"], augment=augment,
                             fusion=cfg.policy.fusion, rng=key, train=False)
            keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(noise_id)
            return normalizer.unnormalize("action", per_world(variables, obs, keys))
        queue = jax.lax.cond(t % n_exec == 0, plan, lambda _: queue, None)
        a = queue[:, t % n_exec]
        s = vstep(s, a)
        rec = {"cube": s.data.qpos[:, CUBE_QPOS:CUBE_QPOS + 3], "tact": s.obs["tactile"].sum(-1),
               "succ": s.ever_success & (s.error == 0), "action": a}
        return (s, hist, queue, rng), rec
    _, recs = jax.lax.scan(step, (s, hist, queue, rng), jnp.arange(steps))
    return recs

f = jax.jit(run_shard)
t0 = time.time()
recs = jax.device_get(f(lp.variables, init, occl, jax.random.PRNGKey(ec.seed), noise, no_touch))
print("rollout s", time.time() - t0)
np.savez(out, idx=noise, init=init, cond=np.asarray([c for c, _ in jobs]), **{k: np.asarray(v) for k, v in recs.items()})
