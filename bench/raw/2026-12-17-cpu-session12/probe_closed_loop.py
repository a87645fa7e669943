"""Closed-loop probe of one trained policy, step by step (session 12, the concat failure).

    python probe_closed_loop.py RUN_DIR N_STATES OUT.json          # N of the 8 CPU-preset states
    ZERO_TAC=1 python probe_closed_loop.py RUN_DIR N_STATES OUT.json   # the policy sees "no contact"

Rolls the policy out as `rgbs_jax.evaluate.make_rollout` does (same observation history, chunking,
normalization and sampler), one jitted env step at a time, and logs per step the env's raw tactile
readings, the normalized ones the policy sees, the executed action and success.
concat_probe_steps.json here is the summary of the runs named in bench/RESULTS.md (session 12).
"""
import sys, json, numpy as np, jax, jax.numpy as jnp
from rgbs_jax import checkpoint as ckpt
from rgbs_jax.policy import Policy
from rgbs_jax.sim import make_env
from rgbs_jax.observation import policy_obs
from envs.tasks import get_task
from envs.tasks.base import select_eval_states, take_eval_states
import os; ZERO_TAC = os.environ.get("ZERO_TAC") == "1"
run = sys.argv[1]; n_states = int(sys.argv[2]) if len(sys.argv) > 2 else 2
lp = ckpt.load_policy(run)
cfg = lp.config
task = get_task(cfg.task)
sel = select_eval_states(task, "demo_range")
idx = take_eval_states(sel, 8, spread=True)[:n_states]
init = jnp.asarray(np.stack([np.asarray(task.eval_states[i]) for i in idx]), jnp.float32)
env = make_env(cfg.task, num_worlds=len(idx), image_size=cfg.data.image_size, saliency_config=cfg.saliency,
               devices=jax.local_devices()[:1], solver_iterations=cfg.eval.solver_iterations)
pol = Policy(lp.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps))
nz = lp.normalizer; pc = pol.config; t_o, n_exec = pc.obs_horizon, pc.n_action_steps
aug = cfg.data.augment_config()
def observe(o):
    return {"rgb": o["rgb"], "saliency": o["saliency"], "proprio": nz.normalize("proprio", o["proprio"]),
            "tactile": nz.normalize("tactile", o["tactile"] * (0.0 if ZERO_TAC else 1.0))}
reset = jax.jit(jax.vmap(env.reset_to)); step = jax.jit(jax.vmap(env.step))
@jax.jit
def plan(hist, key):
    obs = policy_obs(hist["rgb"], hist["saliency"], hist["proprio"], hist["tactile"], augment=aug,
                     fusion=cfg.policy.fusion, rng=key, train=False)
    return nz.unnormalize("action", pol.predict_action_chunk(lp.variables, obs, key))
s = reset(init, jnp.zeros(len(idx), jnp.int32))
hist = jax.tree_util.tree_map(lambda x: jnp.repeat(x[:, None], t_o, 1), observe(s.obs))
rng = jax.random.PRNGKey(0); log = []
steps = cfg.eval.steps or task.episode_steps
for t in range(steps):
    hist = jax.tree_util.tree_map(lambda h, c: jnp.concatenate([h[:, 1:], c[:, None]], 1), hist, observe(s.obs))
    if t % n_exec == 0:
        rng, k = jax.random.split(rng); q = plan(hist, k)
    s = step(s, q[:, t % n_exec])
    tac = np.asarray(s.obs["tactile"]); tn = np.asarray(nz.normalize("tactile", s.obs["tactile"]))
    log.append({"t": t, "raw_max": tac.max(1).tolist(), "norm_absmax": np.abs(tn).max(1).tolist(),
                "n_active": (tac > 1e-3).sum(1).tolist(), "succ": np.asarray(s.ever_success).tolist(),
                "action": np.asarray(q[:, t % n_exec]).tolist(), "tac_norm": tn.tolist()})
    if t % 20 == 0: print(t, log[-1]["raw_max"], log[-1]["norm_absmax"], log[-1]["n_active"], log[-1]["succ"], flush=True)
json.dump(log, open(sys.argv[3] if len(sys.argv) > 3 else "/tmp/probe/log.json", "w"))
