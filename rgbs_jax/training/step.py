"""The pure training step and its compiled form.

One training step is ONE jit-compiled function of (state, device dataset, normalizer) with the
state donated: it samples the batch on device (`rgbs_jax.data.sample_batch`), renders the saliency
maps from the stored dense contacts (`batch_from_windows`), takes the loss gradient, applies the
optax update and the EMA. `make_seeds_step` takes that step of K runs stacked on a leading axis;
`build` memoizes the policy, the initial state and the compiled step per process.

Devices: a `jax.sharding.Mesh` over `jax.devices()` with one axis "data" (`make_mesh`); the batch
is sharded along it, parameters, optimiser state and the dataset are replicated (`replicate`), and
XLA inserts the gradient all-reduce.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from rgbs_jax.config import TrainConfig
from rgbs_jax.data.loader import sample_batch
from rgbs_jax.policy import Policy
from rgbs_jax.training.batch import batch_from_windows
from rgbs_jax.training.state import TrainState, ema_decay, init_train_state, lr_schedule, seed_states, variables_of


def make_mesh(devices=None) -> Mesh:
    """1-D mesh ("data",) over `devices` (default: all of `jax.devices()`)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("data",))


def replicate(tree, mesh: Mesh):
    """`tree` put on every device of `mesh` (fully replicated)."""
    return jax.device_put(tree, NamedSharding(mesh, P()))


def _global_norm(tree):
    """L2 norm over all leaves (optax.global_norm is deprecated in optax 0.2.9 and its successor
    `optax.tree.norm` is missing from older optax releases)."""
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree_util.tree_leaves(tree)))


def make_update(cfg: TrainConfig, policy, tx: optax.GradientTransformation) -> Callable:
    """The pure update (state, raw batch from `sample_batch`) -> (state, metrics).

    Keys: (rng', k_data, k_aug, k_loss) = split(state.rng, 4); k_data is the sampling key of
    `make_train_step` (unused here), rng' becomes the new state's key.
    """

    def update(state: TrainState, raw: dict):
        rng, _, k_aug, k_loss = jax.random.split(state.rng, 4)
        batch = batch_from_windows(raw, cfg, k_aug, train=True)

        def loss_fn(params):
            return policy.compute_loss(variables_of(params, state.extra), batch, k_loss, train=True)

        (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        decay = ema_decay(cfg, state.step)
        ema = jax.tree_util.tree_map(lambda e, p: decay * e + (1.0 - decay) * p, state.ema, params)
        metrics = {
            **{f"train/{k}": v for k, v in terms.items()},
            "train/loss": loss,
            "train/grad_norm": _global_norm(grads),
            "train/lr": lr_schedule(cfg)(state.step),
            "train/ema_decay": decay,
        }
        new = TrainState(step=state.step + 1, params=params, opt_state=opt_state, ema=ema, extra=state.extra, rng=rng)
        return new, metrics

    return update


def make_train_step(cfg: TrainConfig, policy, tx: optax.GradientTransformation, mesh: Mesh | None = None) -> Callable:
    """The pure step (state, dd, normalizer) -> (state, metrics), not yet jitted: samples the
    batch on device with k_data (see `make_update`) and applies the update.

    The sampled batch is constrained to be sharded over the mesh's "data" axis (if a mesh is given).
    """
    batch_size = cfg.train.batch_size
    update = make_update(cfg, policy, tx)

    def shard(x):
        if mesh is None or x.ndim == 0:
            return x
        return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, P("data")))

    def step_fn(state: TrainState, dd, normalizer):
        _, k_data, _, _ = jax.random.split(state.rng, 4)
        raw = jax.tree_util.tree_map(shard, sample_batch(dd, k_data, batch_size, normalizer))
        return update(state, raw)

    return step_fn


def make_seeds_step(step_fn: Callable) -> Callable:
    """`make_train_step`'s pure step over a stacked state (`seed_states`): every seed takes one
    step on its own batch (sampled with its own key) from the shared dataset and normalizer, in
    one program (`jax.vmap` over the seed axis). Metrics come back with the seed axis."""
    return jax.vmap(step_fn, in_axes=(0, None, None))


def compile_train_step(step_fn: Callable, mesh: Mesh) -> Callable:
    """jit with the state donated; state, dataset and normalizer replicated over `mesh`."""
    repl = NamedSharding(mesh, P())
    return jax.jit(step_fn, in_shardings=(repl, repl, repl), out_shardings=(repl, repl), donate_argnums=(0,))


# ----------------------------------------------------------------------------- memoized build

_BUILD_CACHE: dict = {}


def _build_key(cfg: TrainConfig, mesh: Mesh) -> str:
    d = cfg.to_dict()
    for k in ("name", "runs_dir", "eval"):
        d.pop(k)
    d["data"].pop("dataset")
    for k in ("log_every", "save_every", "keep", "best_by", "eval_every", "open_loop_every", "open_loop_windows"):
        d["train"].pop(k)
    return json.dumps([d, [str(x) for x in mesh.devices.flat]], sort_keys=True)


def build(cfg: TrainConfig, dd, normalizer, mesh: Mesh, seeds=None):
    """(Policy, initial TrainState on the host, compiled step), memoized per process.

    The initial state depends only on the config (seed included) and the observation shapes, and
    the compiled step on the config and the mesh, so repeated runs in one process (tests,
    benchmarks, sweeps) initialise and compile once. The host copy is never donated. With K > 1
    `seeds`, the state is those seeds' stacked on a leading axis (`seed_states`) and the step
    takes a step of all of them (`make_seeds_step`); without (or with one seed, which is
    train.seed), one run's state (PRNGKey(train.seed)) and its own step: the state layout of a
    `RunSet`, so that `train(cfg)` and this call share the entry.
    """
    if seeds is not None and len(seeds) == 1:  # one run: its own program (see RunSet)
        cfg, seeds = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=int(seeds[0]))), None
    key = _build_key(cfg, mesh) + ("" if seeds is None else json.dumps(["seeds", list(seeds)]))
    if key not in _BUILD_CACHE:
        policy = Policy(cfg.policy_config)
        if seeds is None:
            state, tx = init_train_state(cfg, policy, dd, normalizer, jax.random.PRNGKey(cfg.train.seed))
            step_fn = make_train_step(cfg, policy, tx, mesh)
        else:
            state, tx = seed_states(cfg, policy, dd, normalizer, seeds)
            step_fn = make_seeds_step(make_train_step(cfg, policy, tx, mesh))
        _BUILD_CACHE.clear()  # keep one entry: states of big models are large
        _BUILD_CACHE[key] = (policy, jax.device_get(state), compile_train_step(step_fn, mesh))
    return _BUILD_CACHE[key]
