"""Does a trained policy's image encoder see where the cube is? The encoder's output features
(per camera, `models.fusion.encode_with_image_features`) for the first observation of the 49
demo-range evaluation states (normal, rendered by the env as `evaluate` does; eval centre crop),
and a leave-one-out ridge read-out of the cube's x and y from each camera's features: R^2 near 1,
the features locate the cube; near 0 or below, they do not. Diagnostic only.

    python encoder_readout.py RUN_OR_CHECKPOINT_DIR ...
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

from envs.tasks import get_task
from envs.tasks.base import select_eval_states, take_eval_states
from rgbs_jax import checkpoint as ckpt
from rgbs_jax.evaluate import rollout_observation
from rgbs_jax.models.fusion import encode_with_image_features
from rgbs_jax.observation import policy_obs
from rgbs_jax.policy import Policy
from rgbs_jax.sim import make_env


def loo_r2(X, y, lam=1e-2):
    X = np.c_[(X - X.mean(0)) / (X.std(0) + 1e-8), np.ones(len(X))]
    pred = np.empty_like(y)
    for i in range(len(y)):
        m = np.arange(len(y)) != i
        A = X[m]
        w = np.linalg.solve(A.T @ A + lam * np.eye(A.shape[1]), A.T @ y[m])
        pred[i] = X[i] @ w
    return 1 - np.sum((pred - y) ** 2) / np.sum((y - y.mean()) ** 2)


env = None
for run_dir in sys.argv[1:]:
    lp = ckpt.load_policy(run_dir)
    cfg = lp.config
    task = get_task(cfg.task)
    idx = take_eval_states(select_eval_states(task, "demo_range"), 49, spread=True)
    init = np.stack([task.eval_states[i] for i in idx]).astype(np.float32)
    if env is None:
        env = make_env(
            cfg.task,
            num_worlds=len(idx),
            image_size=cfg.data.image_size,
            saliency_config=cfg.saliency,
            devices=jax.local_devices()[:1],
            physics=cfg.physics,
        )
    s = jax.vmap(env.reset_to)(init, jnp.zeros(len(idx), jnp.int32))
    o = rollout_observation(s.obs, lp.normalizer, None, jnp.zeros(len(idx), bool))
    pc = lp.policy_config
    hist = jax.tree_util.tree_map(lambda x: jnp.repeat(x[:, None], pc.obs_horizon, axis=1), o)
    obs = policy_obs(
        hist["rgb"],
        hist["saliency"],
        hist["proprio"],
        hist["tactile"],
        augment=cfg.data.augment_config(),
        fusion=cfg.policy.fusion,
        rng=jax.random.PRNGKey(0),
        train=False,
    )
    policy = Policy(pc)
    _, feats = encode_with_image_features(policy.fusion, lp.variables["fusion"], obs)
    f = np.asarray(feats[0], np.float64).reshape(len(idx), pc.obs_horizon, -1, feats[0].shape[-1])[:, -1]
    cube = init[:, :2]
    line = [f"{run_dir}: alive units {int(np.sum(np.any(f.reshape(-1, f.shape[-1]) > 0, axis=0)))} / {f.shape[-1]}"]
    for c in range(f.shape[1]):
        fc = f[:, c][:, f[:, c].std(0) > 1e-9]
        r2 = [loo_r2(fc, cube[:, k]) if fc.shape[1] else float("nan") for k in range(2)]
        line.append(f"camera {c}: {fc.shape[1]} varying features, LOO R^2 of cube x {r2[0]:+.2f}, y {r2[1]:+.2f}")
    both = f.reshape(len(idx), -1)
    both = both[:, both.std(0) > 1e-9]
    line.append(f"both: LOO R^2 x {loo_r2(both, cube[:, 0]):+.2f}, y {loo_r2(both, cube[:, 1]):+.2f}")
    print("\n   ".join(line), flush=True)
