"""The train state (`TrainState`), the optimiser and its schedule, the EMA decay, and the initial
state of one run or of K runs stacked on a leading run axis (`seed_states`)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rgbs_jax.config import TrainConfig
from rgbs_jax.data.loader import sample_batch
from rgbs_jax.training.batch import batch_from_windows


@struct.dataclass
class TrainState:
    """Everything a training step changes (a pytree; checkpointed whole).

    Attributes:
      step: () int32 optimiser steps done.
      params: trainable collections {"fusion": ..., "head": ...} (`Policy.params_of`).
      opt_state: optax state.
      ema: EMA of params (same structure), the weights used for evaluation.
      extra: the non-"params" variable collections (frozen BatchNorm statistics), constant.
      rng: PRNG key; each step splits its keys from it.
    """

    step: jax.Array
    params: Any
    opt_state: Any
    ema: Any
    extra: Any
    rng: jax.Array


def variables_of(params, extra) -> dict:
    """Policy variables from params and the other collections."""
    return {k: {**extra[k], "params": params[k]} for k in params}


def lr_schedule(cfg: TrainConfig) -> optax.Schedule:
    """Linear warmup to optim.lr over warmup_steps, then cosine to 0 at train.steps (or constant)."""
    o, steps = cfg.optim, cfg.train.steps
    warm = min(o.warmup_steps, steps)
    if o.schedule == "cosine":
        return optax.warmup_cosine_decay_schedule(0.0, o.lr, max(warm, 0), max(steps, warm + 1), 0.0)
    return optax.join_schedules([optax.linear_schedule(0.0, o.lr, max(warm, 1)), optax.constant_schedule(o.lr)], [warm])


def make_optimizer(cfg: TrainConfig, trainable_mask) -> optax.GradientTransformation:
    """Adam (weight decay added to the gradient, as torch.optim.Adam) or AdamW (decoupled), with
    the schedule of `lr_schedule`, optional global-norm clipping; frozen weights get no update."""
    o = cfg.optim
    sched = lr_schedule(cfg)
    parts = []
    if o.grad_clip is not None:
        parts.append(optax.clip_by_global_norm(o.grad_clip))
    if o.optimizer == "adam":
        if o.weight_decay:
            parts.append(optax.add_decayed_weights(o.weight_decay))
        parts += [optax.scale_by_adam(o.b1, o.b2, o.eps), optax.scale_by_learning_rate(sched)]
    else:
        parts.append(optax.adamw(sched, o.b1, o.b2, o.eps, weight_decay=o.weight_decay))
    tx = optax.chain(*parts)
    labels = jax.tree_util.tree_map(lambda m: "train" if m else "frozen", trainable_mask)
    return optax.multi_transform({"train": tx, "frozen": optax.set_to_zero()}, labels)


def ema_decay(cfg: TrainConfig, step):
    """diffusion_policy's EMA decay after `step` updates: min(max, 1 - (1 + step) ** -power)."""
    d = 1.0 - (1.0 + step.astype(jnp.float32)) ** (-cfg.optim.ema_power)
    return jnp.clip(d, 0.0, cfg.optim.ema_decay)


def example_batch(cfg: TrainConfig, dd, normalizer) -> dict:
    """A training batch of 2 windows (for shapes at init)."""
    fn = jax.jit(lambda d, n, k: batch_from_windows(sample_batch(d, k, 2, n), cfg, k, train=False))
    return fn(dd, normalizer, jax.random.PRNGKey(0))


def init_train_state(
    cfg: TrainConfig, policy, dd, normalizer, rng, batch=None
) -> tuple[TrainState, optax.GradientTransformation]:
    """Initial TrainState (parameters from `rng`) and the optimiser; `batch`: an `example_batch`
    to take the shapes from (built here if None)."""
    k_init, k_run = jax.random.split(rng)
    batch = example_batch(cfg, dd, normalizer) if batch is None else batch
    variables = policy.init(k_init, batch["obs"])
    params = policy.params_of(variables)
    extra = {k: {c: v for c, v in variables[k].items() if c != "params"} for k in variables}
    tx = make_optimizer(cfg, policy.trainable_mask(params))
    state = TrainState(
        step=jnp.zeros((), jnp.int32),
        params=params,
        opt_state=tx.init(params),
        ema=jax.tree_util.tree_map(jnp.copy, params),
        extra=extra,
        rng=k_run,
    )
    return state, tx


# ----------------------------------------------------------------------------- K runs stacked


def seed_states(cfg: TrainConfig, policy, dd, normalizer, seeds) -> tuple[TrainState, optax.GradientTransformation]:
    """The initial TrainStates of `seeds` (each exactly `init_train_state` with
    PRNGKey(seed)) stacked on a leading seed axis: parameters, optimizer state, EMA and the key
    that samples each seed's batches. One optimizer serves all (it holds no per-seed data)."""
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct ints, at least one; got {seeds}")
    states, tx, batch = [], None, example_batch(cfg, dd, normalizer)
    for s in seeds:
        st, tx = init_train_state(cfg, policy, dd, normalizer, jax.random.PRNGKey(s), batch)
        states.append(st)
    return stack_states(states), tx


def stack_states(states) -> TrainState:
    """TrainStates (same structure) -> one with a leading axis of len(states)."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)


def unstack_state(state: TrainState, i: int) -> TrainState:
    """Seed i of a stacked TrainState: a TrainState like one run's (checkpoint, export, evaluate)."""
    return jax.tree_util.tree_map(lambda x: x[i], state)
