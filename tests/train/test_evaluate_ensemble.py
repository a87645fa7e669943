"""ACT's temporal ensembling in the closed-loop rollout (`evaluate.make_rollout` with
`ACTConfig.temporal_ensemble_coeff`) against the original ACT's evaluation loop (tonyzhaozh/act,
imitate_episodes.py: `all_time_actions`), stepped here in Python on the same env."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rgbs_train_testutil import make_checkpoint, tiny_cfg, write_dataset

from envs.tasks import get_task
from rgbs_jax import checkpoint as ckpt
from rgbs_jax import evaluate as E
from rgbs_jax.observation import policy_obs
from rgbs_jax.policy import Policy

STEPS = 6
COEFF = 0.01


def original_act_ensemble(windows: np.ndarray, t: int, coeff: float) -> np.ndarray:
    """imitate_episodes.py's temporal aggregation at step t: windows[t'] (W_worlds, k, A) predicted
    at step t' covers steps t' .. t' + k - 1; the predictions for step t, oldest first, weighted
    exp(-coeff i) normalised."""
    k = windows.shape[2]
    preds = np.stack([windows[s][:, t - s] for s in range(max(0, t - k + 1), t + 1)], axis=0)  # (n, W, A)
    w = np.exp(-coeff * np.arange(len(preds)))
    w = w / w.sum()
    return np.sum(preds * w[:, None, None], axis=0)


@pytest.mark.slow
def test_temporal_ensembling_rollout_is_the_original_acts_loop(tmp_path, env_factory):
    """The compiled rollout with temporal_ensemble_coeff 0.01 (a fresh tiny ACT: its z = 0 window
    is deterministic) ends in the state that the original's loop reaches on the same env: a window
    predicted every step, the executed action the weighted mean of every prediction for that step;
    the action queue's actions end elsewhere. (81 s to 8.5 min on the shared 2-core CPU: slow.)"""
    ds = str(write_dataset(tmp_path / "demos.zarr"))
    cfg = tiny_cfg(tmp_path, ds, f"policy.head_config.temporal_ensemble_coeff={COEFF}", head="act", name="te")
    lp = ckpt.load_policy(make_checkpoint(cfg, ds))
    policy = Policy(lp.policy_config)
    assert policy.temporal_ensemble_coeff == COEFF and lp.policy_config.obs_horizon == 1
    env = env_factory("pick_place")
    W = env.config.num_worlds
    init = jnp.asarray(np.stack([get_task("pick_place").eval_states[i] for i in range(W)]), jnp.float32)
    occluded = jnp.zeros((W,), bool)
    roll = E.make_rollout(env, policy, lp.config, lp.normalizer, STEPS, (0,), STEPS)
    out = roll(lp.variables, init, occluded, jax.random.PRNGKey(0))

    norm, augment = lp.normalizer, lp.config.data.augment_config()
    reset, step = jax.jit(jax.vmap(env.reset_to)), jax.jit(jax.vmap(env.step))

    @jax.jit
    def window(variables, raw):
        o = E.rollout_observation(raw, norm)
        obs = policy_obs(
            o["rgb"][:, None],
            o["saliency"][:, None],
            o["proprio"][:, None],
            o["tactile"][:, None],
            augment=augment,
            fusion=lp.config.policy.fusion,
            rng=jax.random.PRNGKey(1),
            train=False,
        )
        return norm.unnormalize("action", policy.predict_ensemble_window(variables, obs, jax.random.PRNGKey(2)))

    s = queue = reset(init, occluded)
    windows, executed = [], []
    for t in range(STEPS):
        windows.append(np.asarray(window(lp.variables, s.obs)))
        action = original_act_ensemble(np.stack(windows), t, COEFF)
        executed.append(action)
        s = step(s, jnp.asarray(action, jnp.float32))
        queue = step(queue, jnp.asarray(windows[0][:, t], jnp.float32))  # the action queue's, for scale
    got, want, other = (np.asarray(x) for x in (out["final_qpos"], s.data.qpos, queue.data.qpos))
    print(
        f"final qpos: |rollout - original loop| {np.abs(got - want).max():.3g}, "
        f"|action queue - original loop| {np.abs(other - want).max():.3g}"
    )
    k = windows[0].shape[1]
    assert k == lp.policy_config.action_horizon
    # the queue would execute window 0's step-t action; the ensemble's differs from step 1 on
    gap = max(np.abs(executed[t] - windows[0][:, t]).max() for t in range(1, STEPS))
    assert gap > 1e-4, f"ensembled actions equal the first chunk's (gap {gap:.2g}): the test cannot tell"
    np.testing.assert_allclose(
        np.asarray(out["first_chunk"]), windows[0][:, : lp.policy_config.n_action_steps], rtol=0, atol=1e-5
    )
    # measured: 6e-4 against 0.99 for the queue (float32 differences of the batched and per-world
    # prediction, grown by 6 steps of physics)
    assert np.abs(got - want).max() < 1e-2 * np.abs(other - want).max()
    np.testing.assert_allclose(got, want, rtol=0, atol=3e-3)
