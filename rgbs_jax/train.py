"""`python -m rgbs_jax.train`: collect (if needed), train, evaluate and export one experiment.

    python -m rgbs_jax.train                                   # the default job (module docstring
                                                               # of rgbs_jax.config; CPU preset
                                                               # on a machine without a GPU)
    python -m rgbs_jax.train --config train/pick_place_dp.toml --set policy.fusion=concat
    python -m rgbs_jax.train --preset cpu --set train.steps=200 --eval-episodes 2
    python -m rgbs_jax.train --config train/pick_place_dp.toml --seeds 0 1 2   # 3 seeds, one program

The library part (`init_train_state`, `make_train_step`, `train`) is pure and testable; `main` only
parses arguments. One training step is ONE jit-compiled function of (state, device dataset,
normalizer) with the state donated: it samples the batch on device (`rgbs_jax.data.sample_batch`),
renders the saliency maps from the stored dense contacts with the run's `SaliencyConfig`
(`saliency_from_contacts`, the renderer of the env and the runtime), augments RGB and saliency
alike, draws the RGB overlay for the `rgb_overlay` fusion, takes the loss gradient, applies the
optax update and the EMA. No host data loader.

Devices. A `jax.sharding.Mesh` over `jax.devices()` with one axis "data": the batch is sharded
along it (batch_size must divide by the device count), parameters, optimiser state and the
dataset are replicated; XLA inserts the gradient all-reduce. The same code runs on 1 device. For
several hosts call `jax.distributed.initialize()` (coordinator address, process count and id from
the cluster's environment) before anything else touches JAX: `jax.devices()` then spans all hosts
and the mesh with it; each host must see the same dataset path. Only process 0 writes metrics
(checkpoints are written by all, as orbax requires).

Resume. The state (params, optimiser state, EMA, RNG key and step) is checkpointed every
`train.save_every` steps; rerunning the same command on an existing run directory (or `--resume`)
restores the last committed checkpoint and continues bit-for-bit (the per-step keys are split from
the restored RNG). `--fresh` moves an existing run directory aside instead.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import provenance
from rgbs_jax.config import PRESETS, TrainConfig, config_diffs, load_config, resolve_stored
from rgbs_jax.data.augment import erase_images
from rgbs_jax.observation import policy_obs, window_saliency

DEVICE_KEYS = ("rgb", "proprio", "action", "tactile", "contact_pos", "contact_mag", "contact_mask")
# Per-frame dataset arrays put on device too when the dataset has them: "correction" (True while
# the expert corrects from touch), to check the decision windows of the open-loop metrics
# (`rgbs_jax.diagnostics`).
OPTIONAL_DEVICE_KEYS = ("correction",)


# ----------------------------------------------------------------------------- batches

def batch_from_windows(raw: dict, cfg: TrainConfig, rng, train: bool = True) -> dict:
    """A `sample_batch` result -> the policy's training batch {"obs", "action"[, "action_is_pad"]}.

    ACT's L1 is masked on padded actions (the paper's "L1 masked action reconstruction loss"); DP
    and BC-MLP regress every position, as diffusion_policy.
    """
    o = raw["obs"]
    sal = window_saliency(o, raw["camera"], cfg.saliency, cfg.data.image_size)
    proprio = o["proprio"]
    if train and cfg.data.proprio_noise > 0:  # observation noise: the targets stay clean
        noise = jax.random.normal(jax.random.fold_in(rng, 1), proprio.shape, proprio.dtype)
        proprio = proprio + cfg.data.proprio_noise * noise
    rgb = o["rgb"]
    if train and cfg.data.erase_prob > 0:  # random erasing of the RGB only (DataConfig)
        rgb = erase_images(jax.random.fold_in(rng, 2), rgb, prob=cfg.data.erase_prob,
                           fraction=cfg.data.erase_fraction, shared_axes=(1,))
    obs = policy_obs(rgb, sal, proprio, o["tactile"], augment=cfg.data.augment_config(),
                     fusion=cfg.policy.fusion, rng=rng, train=train)
    batch = {"obs": obs, "action": raw["action"]}
    if cfg.policy.head == "act":
        batch["action_is_pad"] = raw["is_pad"]
    return batch


# ----------------------------------------------------------------------------- state / optimiser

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
    return optax.join_schedules([optax.linear_schedule(0.0, o.lr, max(warm, 1)), optax.constant_schedule(o.lr)],
                                [warm])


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
    from rgbs_jax.data.loader import sample_batch
    fn = jax.jit(lambda d, n, k: batch_from_windows(sample_batch(d, k, 2, n), cfg, k, train=False))
    return fn(dd, normalizer, jax.random.PRNGKey(0))


def init_train_state(cfg: TrainConfig, policy, dd, normalizer, rng,
                     batch=None) -> tuple[TrainState, optax.GradientTransformation]:
    """Initial TrainState (parameters from `rng`) and the optimiser; `batch`: an `example_batch`
    to take the shapes from (built here if None)."""
    k_init, k_run = jax.random.split(rng)
    batch = example_batch(cfg, dd, normalizer) if batch is None else batch
    variables = policy.init(k_init, batch["obs"])
    params = policy.params_of(variables)
    extra = {k: {c: v for c, v in variables[k].items() if c != "params"} for k in variables}
    tx = make_optimizer(cfg, policy.trainable_mask(params))
    state = TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=tx.init(params),
                       ema=jax.tree_util.tree_map(jnp.copy, params), extra=extra, rng=k_run)
    return state, tx


# ----------------------------------------------------------------------------- the step

def make_mesh(devices=None) -> Mesh:
    """1-D mesh ("data",) over `devices` (default: all of `jax.devices()`)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("data",))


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
        metrics = {**{f"train/{k}": v for k, v in terms.items()}, "train/loss": loss,
                   "train/grad_norm": _global_norm(grads), "train/lr": lr_schedule(cfg)(state.step),
                   "train/ema_decay": decay}
        new = TrainState(step=state.step + 1, params=params, opt_state=opt_state, ema=ema,
                         extra=state.extra, rng=rng)
        return new, metrics

    return update


def make_train_step(cfg: TrainConfig, policy, tx: optax.GradientTransformation,
                    mesh: Mesh | None = None) -> Callable:
    """The pure step (state, dd, normalizer) -> (state, metrics), not yet jitted: samples the
    batch on device with k_data (see `make_update`) and applies the update.

    The sampled batch is constrained to be sharded over the mesh's "data" axis (if a mesh is given).
    """
    from rgbs_jax.data.loader import sample_batch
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


# ----------------------------------------------------------------------------- open-loop error

def open_loop_window_ids(dd, n: int, seed: int) -> np.ndarray:
    """`n` fixed window indices of `dd` (a seeded choice; all windows, repeated, if fewer)."""
    total = dd.num_windows
    rng = np.random.default_rng(seed)
    if total >= n:
        return np.sort(rng.choice(total, n, replace=False)).astype(np.int32)
    return np.resize(np.arange(total, dtype=np.int32), n)


def mean_action(dd, normalizer) -> jax.Array:
    """(action_dim,) mean of the normalized actions over the frames of `dd` (the trivial
    predictor the open-loop error is compared with)."""
    return jnp.mean(normalizer.normalize("action", dd.data["action"]), axis=0)


def reads_touch(fusion: str) -> bool:
    """Whether the policy of `fusion` sees touch: the saliency maps (RGB-S variants, and the RGB
    overlay, drawn from them) or the tactile vector (concat, FiLM, cross-attention, CLIP)."""
    from rgbs_jax.models.fusion import REQUIRED_KEYS
    return fusion == "rgb_overlay" or bool({"saliency", "tactile"} & set(REQUIRED_KEYS[fusion]))


def remove_touch(raw: dict, normalizer) -> dict:
    """A `gather_windows` result as the sensors would have read it without any contact: no
    dense contacts (so all-zero saliency maps) and the tactile vector of zero readings
    (normalized like the rest when `normalizer` holds tactile statistics)."""
    o = dict(raw["obs"])
    o["contact_mask"] = jnp.zeros_like(o["contact_mask"])
    o["contact_mag"] = jnp.zeros_like(o["contact_mag"])
    if "contact_force" in o:
        o["contact_force"] = jnp.zeros_like(o["contact_force"])
    zero = jnp.zeros_like(o["tactile"])
    if normalizer is not None and "tactile" in normalizer.stats:
        zero = normalizer.normalize("tactile", zero)
    o["tactile"] = zero
    return {**raw, "obs": o}


def make_open_loop_error(cfg: TrainConfig) -> Callable:
    """The jitted open-loop error (variables, dd, normalizer, window_ids, mean, rng) -> metrics.

    Samples the full action window of each window's observations with the policy's sampler (the
    evaluation sampler of the config for DP) and compares it with the demonstration's, in
    normalized units over all positions and dimensions: {"mae", "mse", "mean_mae", "mean_mse",
    "hold_mae", "hold_mse"}, "mean_*" for the predictor that always outputs the dataset's mean
    action and "hold_*" for the one that repeats the last executed action (the action of frame
    t - 1, t the current frame; the episode's first action at its first frame) over the window.
    This is diffusion_policy's `train_action_mse_error`, plus the baselines that say whether it is
    small. Per window (B,) also "window_mae", "window_mean_mae", "window_hold_mae" and, for a
    policy that reads touch, "window_effect" and "window_contact" (`diagnostics.summarize` takes
    means over any subset of the windows, e.g. the decision windows).

    For a fusion that reads touch (`reads_touch`) also "touch_effect": how much the policy's
    actions depend on touch, the mean |a - a_without_touch| (normalized units, the same sampling
    key) over the windows whose observed frames have a contact, "contact_windows" of them; the
    same windows with touch removed (`remove_touch`) give a_without_touch. Zero at
    initialization for RGB-S (its saliency weights start at zero) and for as long as the policy
    does not use its touch input.
    It costs a second sampling pass over the same windows.

    For a fusion with an image encoder (all but ``clip``) also "alive_units" of "units": the
    visual encoders' output units that are positive for at least one of the windows' images
    (`fusion.alive_units`). A ReLU unit at 0 for every image is dead and stays so (no gradient);
    a policy with none left is blind, and its touch effect through RGB-S is exactly 0.
    """
    from rgbs_jax.models.fusion import alive_units, encode_with_image_features
    from rgbs_jax.data.loader import gather_windows
    from rgbs_jax.policy import Policy
    sampling = Policy(cfg.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps))
    touch = reads_touch(cfg.policy.fusion)

    def fn(variables, dd, normalizer, ids, mean, rng):
        raw = gather_windows(dd, ids, normalizer)
        batch = batch_from_windows(raw, cfg, rng, train=False)
        # predict_full_chunk = encode + sample_from_condition; encoded here once with the image
        # encoders' features for the live-unit count
        g, features = encode_with_image_features(sampling.fusion, variables["fusion"], batch["obs"])
        pred = sampling.sample_from_condition(variables, g, batch["obs"]["proprio"], rng)
        start = dd.episode_start[raw["episode"]]
        prev = dd.data["action"][jnp.maximum(start + raw["step"] - 1, start)]  # (B, 22) frame t - 1
        if normalizer is not None and "action" in normalizer.stats:
            prev = normalizer.normalize("action", prev)
        err, base, hold = pred - batch["action"], mean - batch["action"], prev[:, None] - batch["action"]
        per_window = lambda x: jnp.mean(x, axis=tuple(range(1, x.ndim)))  # noqa: E731
        out = {"mae": jnp.mean(jnp.abs(err)), "mse": jnp.mean(err ** 2),
               "mean_mae": jnp.mean(jnp.abs(base)), "mean_mse": jnp.mean(base ** 2),
               "hold_mae": jnp.mean(jnp.abs(hold)), "hold_mse": jnp.mean(hold ** 2),
               "window_mae": per_window(jnp.abs(err)), "window_mean_mae": per_window(jnp.abs(base)),
               "window_hold_mae": per_window(jnp.abs(hold))}
        alive, units = alive_units(features)
        if units:
            out["alive_units"], out["units"] = alive, jnp.asarray(units)
        if touch:
            bare = batch_from_windows(remove_touch(raw, normalizer), cfg, rng, train=False)
            effect = jnp.mean(jnp.abs(pred - sampling.predict_full_chunk(variables, bare["obs"], rng)),
                              axis=tuple(range(1, pred.ndim)))
            contact = jnp.any(raw["obs"]["contact_mask"].reshape(pred.shape[0], -1), axis=1)
            n = jnp.sum(contact)
            out["touch_effect"] = jnp.sum(jnp.where(contact, effect, 0.0)) / jnp.maximum(n, 1)
            out["contact_windows"] = n
            out["window_effect"], out["window_contact"] = effect, contact
        return out

    return jax.jit(fn)


def _global_norm(tree):
    """L2 norm over all leaves (optax.global_norm is deprecated in optax 0.2.9 and its successor
    `optax.tree.norm` is missing from older optax releases)."""
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree_util.tree_leaves(tree)))


def compile_train_step(step_fn: Callable, mesh: Mesh) -> Callable:
    """jit with the state donated; state, dataset and normalizer replicated over `mesh`."""
    repl = NamedSharding(mesh, P())
    return jax.jit(step_fn, in_shardings=(repl, repl, repl), out_shardings=(repl, repl),
                   donate_argnums=(0,))


def replicate(tree, mesh: Mesh):
    return jax.device_put(tree, NamedSharding(mesh, P()))


# ----------------------------------------------------------------------------- several seeds at once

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


def make_seeds_step(step_fn: Callable) -> Callable:
    """`make_train_step`'s pure step over a stacked state: every seed takes one step on its own
    batch (sampled with its own key) from the shared dataset and normalizer, in one program
    (`jax.vmap` over the seed axis). Metrics come back with the seed axis."""
    return jax.vmap(step_fn, in_axes=(0, None, None))


# ----------------------------------------------------------------------------- VT-CLIP stage 1

VTCLIP_DIR = "vtclip"  # <run>/vtclip/: stage 1's metrics.csv, tb/ and summary.json
VTCLIP_HELDOUT_PAIRS = 256


def vtclip_model(cfg: TrainConfig):
    """The stage-1 `VTClip` of a ``clip`` run: the sizes of its fusion's encoders (App. D)."""
    from rgbs_jax.models.clip import VTClip
    f = cfg.policy_config.fusion
    return VTClip(num_cameras=f.num_cameras, embed_dim=f.clip_embed_dim, proj_dim=f.clip_proj_dim,
                  tactile_hidden=f.clip_tactile_hidden, norm=f.norm, width=f.resnet_width)


def vtclip_pairs(obs: dict, window: int) -> dict:
    """Policy observations (`batch_from_windows`) -> stage-1 pairs of their current step: "rgb"
    (B, C, h, w, 3) and "tactile" (B, window, 44), the tactile history window exactly as the
    ``clip`` fusion builds it from the same observation (`models.clip.tactile_windows`).
    Only the current step is paired: the T_o steps of one window are near-duplicates, which as
    each other's negatives would only teach the encoders to tell them apart."""
    from rgbs_jax.models.clip import tactile_windows
    return {"rgb": jnp.asarray(obs["rgb"][:, -1], jnp.float32),
            "tactile": tactile_windows(jnp.asarray(obs["tactile"], jnp.float32), window)[:, -1]}


def vtclip_schedule(cfg: TrainConfig) -> optax.Schedule:
    """Stage 1's learning rate: linear warmup over the first tenth of train.clip_pretrain_steps to
    train.clip_pretrain_lr, then cosine to 0."""
    steps = cfg.train.clip_pretrain_steps
    warm = max(steps // 10, 1)
    return optax.warmup_cosine_decay_schedule(0.0, cfg.train.clip_pretrain_lr, warm, max(steps, warm + 1), 0.0)


def vtclip_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    """Stage 1's AdamW (`vtclip_schedule`, weight decay 1e-4)."""
    return optax.adamw(vtclip_schedule(cfg), weight_decay=1e-4)


def make_vtclip_step(cfg: TrainConfig, model, tx) -> Callable:
    """Pure stage-1 step (state, key, dd, normalizer) -> (state, {"loss"}): samples
    train.batch_size * T_o training windows (the images a policy step encodes), augments them as
    policy training does and takes one CLIP-loss step (`models.clip.make_clip_train_step`)."""
    from rgbs_jax.data.loader import sample_batch
    from rgbs_jax.models.clip import make_clip_train_step
    update = make_clip_train_step(model, tx)
    n = cfg.train.batch_size * cfg.policy_config.obs_horizon
    window = cfg.policy_config.fusion.clip_tactile_window

    def step(state, key, dd, normalizer):
        k_data, k_aug = jax.random.split(jax.random.fold_in(key, state.step))
        obs = batch_from_windows(sample_batch(dd, k_data, n, normalizer), cfg, k_aug, train=True)["obs"]
        return update(state, vtclip_pairs(obs, window))

    return step


def make_vtclip_retrieval(cfg: TrainConfig, model) -> Callable:
    """Pure (variables, dd, normalizer, ids) -> {"loss", "top1", "top1_chance", "loss_chance"} of
    stage 1 on fixed windows (centre crop): the CLIP loss, and how often an image retrieves its
    own tactile window among the N (correct when the retrieved window equals its own: windows
    without contact are all alike), against chance (the mean share of equal windows) and log N."""
    from rgbs_jax.data.loader import gather_windows
    from rgbs_jax.models.clip import clip_loss
    window = cfg.policy_config.fusion.clip_tactile_window

    def fn(variables, dd, normalizer, ids):
        raw = gather_windows(dd, ids, normalizer)
        pairs = vtclip_pairs(batch_from_windows(raw, cfg, jax.random.PRNGKey(0), train=False)["obs"], window)
        zv, zt, scale = model.apply(variables, pairs["rgb"], pairs["tactile"])
        flat = pairs["tactile"].reshape(pairs["tactile"].shape[0], -1)
        same = jnp.all(jnp.abs(flat[:, None] - flat[None]) < 1e-6, axis=-1)  # (N, N) equal windows
        best = jnp.argmax(zv @ zt.T, axis=1)
        n = ids.shape[0]
        return {"loss": clip_loss(zv, zt, scale), "top1": jnp.mean(same[jnp.arange(n), best]),
                "top1_chance": jnp.mean(same), "loss_chance": jnp.log(jnp.float32(n))}

    return fn


def pretrain_vtclip(cfgs: list[TrainConfig], dd, heldout, normalizer, *, progress: bool = True) -> dict:
    """VT-CLIP stage 1 (App. D) for the runs `cfgs` (one config differing in train.seed), all seeds
    in one program (a `jax.vmap` over a seed axis, like `train_seeds`): the vision and tactile
    encoders of each seed are trained with the symmetric CLIP loss for train.clip_pretrain_steps on
    the training windows, from PRNGKey(seed) folded with 1 (not the policy's init key).

    Every train.log_every steps each run's `<run>/vtclip/metrics.csv` (and tb/) gets the mean
    training loss and, when there are held-out episodes, the loss and image->touch retrieval on
    up to 256 held-out windows (`make_vtclip_retrieval`; `pretrain/heldout_*`); the last row also
    goes to `<run>/vtclip/summary.json`. Returns the stage-1 variables with a leading seed axis,
    for `graft_pretrained_vtclip`."""
    from tqdm import tqdm

    from rgbs_jax.metrics import MetricsLogger
    from rgbs_jax.models.clip import init_clip_state
    cfg = cfgs[0]
    model, tx = vtclip_model(cfg), vtclip_optimizer(cfg)
    steps = cfg.train.clip_pretrain_steps
    example = vtclip_pairs(example_batch(cfg, dd, normalizer)["obs"], cfg.policy_config.fusion.clip_tactile_window)
    keys = jnp.stack([jax.random.fold_in(jax.random.PRNGKey(c.train.seed), 1) for c in cfgs])
    state = jax.vmap(lambda k: init_clip_state(model, tx, k, example))(keys)
    step = jax.jit(jax.vmap(make_vtclip_step(cfg, model, tx), in_axes=(0, 0, None, None)), donate_argnums=0)
    retrieval = None
    if heldout is not None:
        ids = jnp.asarray(open_loop_window_ids(heldout, VTCLIP_HELDOUT_PAIRS, cfg.train.seed))
        # the held-out frames are arguments, not constants baked into the program
        retrieval = jax.jit(jax.vmap(make_vtclip_retrieval(cfg, model), in_axes=(0, None, None, None)))
    dirs = [os.path.join(c.run_dir, VTCLIP_DIR) for c in cfgs]
    loggers = [None] * len(cfgs)
    if jax.process_index() == 0:  # a stage 1 cut short starts over: its old rows go
        for d in dirs:
            os.makedirs(d, exist_ok=True)
        loggers = [MetricsLogger(d, resume_step=0) for d in dirs]
    schedule = vtclip_schedule(cfg)
    print(f"VT-CLIP stage 1 of {', '.join(c.name for c in cfgs)}: {steps} steps of "
          f"{cfg.train.batch_size * cfg.policy_config.obs_horizon} image-touch pairs")
    bar = tqdm(total=steps, disable=not progress, dynamic_ncols=True, desc="VT-CLIP")
    pending, vals = [], [{} for _ in cfgs]
    for i in range(steps):
        state, m = step(state, keys, dd, normalizer)
        pending.append(m["loss"])
        bar.update(1)
        k = i + 1
        if k % cfg.train.log_every == 0 or k == steps:
            loss = np.mean(np.asarray(jax.device_get(pending)), axis=0)  # (K,)
            pending = []
            ev = {} if retrieval is None else jax.device_get(retrieval(state.variables, heldout, normalizer, ids))
            for r, lg in enumerate(loggers):
                vals[r] = {"pretrain/loss": float(loss[r]), "pretrain/lr": float(schedule(i)),
                           **{f"pretrain/heldout_{n}": float(v[r]) for n, v in ev.items()}}
                if lg is not None:
                    lg.log(k, vals[r])
            post = {"loss": "/".join(f"{x:.3f}" for x in loss)}
            if ev:
                post["top1"] = "/".join(f"{x:.2f}" for x in ev["top1"]) + f" (chance {float(ev['top1_chance'][0]):.2f})"
            bar.set_postfix(post)
    bar.close()
    for d, lg, v in zip(dirs, loggers, vals):
        if lg is not None:
            lg.close()
            ckpt.write_json_atomic(os.path.join(d, "summary.json"), {"steps": steps, **v})
    if vals[0]:
        print("VT-CLIP stage 1 done: " + "; ".join(
            f"{c.name}: loss {v['pretrain/loss']:.3f}" + (
                f", held-out loss {v['pretrain/heldout_loss']:.3f} (log N {v['pretrain/heldout_loss_chance']:.3f}), "
                f"top-1 {v['pretrain/heldout_top1']:.2f} (chance {v['pretrain/heldout_top1_chance']:.2f})"
                if "pretrain/heldout_loss" in v else "") for c, v in zip(cfgs, vals)))
    return state.variables


def graft_pretrained_vtclip(state: TrainState, clip_variables, stacked: bool) -> TrainState:
    """The TrainState with stage 1's encoders in its fusion (params and EMA; BatchNorm statistics
    in `extra`): `models.clip.graft_vtclip` per seed. `clip_variables` has a leading seed axis
    (`pretrain_vtclip`); `state` too when `stacked`, else it is one run's and takes seed 0."""
    from rgbs_jax.models.clip import graft_vtclip
    if not stacked:
        clip_variables = jax.tree_util.tree_map(lambda x: x[0], clip_variables)

    def graft(params):
        fused = graft_vtclip(variables_of(params, state.extra)["fusion"], clip_variables)
        return {**params, "fusion": fused["params"]}, {c: v for c, v in fused.items() if c != "params"}

    params, extra_f = graft(state.params)
    ema = jax.tree_util.tree_map(jnp.copy, params)  # EMA = params at step 0; own buffers (donated)
    return state.replace(params=params, ema=ema, extra={**state.extra, "fusion": extra_f})


# ----------------------------------------------------------------------------- the job

def ensure_dataset(cfg: TrainConfig) -> str:
    """The dataset path. When it holds fewer than `cfg.num_demos + data.val_episodes` episodes
    (or is missing) the scripted expert collects the rest there first (collection resumes: the
    stored episodes are kept). A dataset named by `data.dataset` that is smaller is used as it is,
    with a notice."""
    from rgbs_jax.data.storage import DatasetReader
    path = cfg.dataset_path
    n = cfg.num_demos + cfg.data.val_episodes
    have = DatasetReader(path).num_episodes if os.path.exists(os.path.join(path, "zarr.json")) else 0
    if have >= n:
        return path
    if have and cfg.data.dataset is not None:
        print(f"note: dataset {path} holds {have} episodes, fewer than data.num_demos + "
              f"data.val_episodes = {n}; training on what it holds")
        return path
    try:
        from rgbs_jax import collect as collect_lib  # lazily: the collector is a separate module
    except ImportError as e:
        raise FileNotFoundError(f"dataset {path!r} is missing and rgbs_jax.collect is not available "
                                f"to collect it ({e})") from None
    from rgbs_jax.sim import make_env
    worlds = min(cfg.data.collect_worlds, n - have)
    held = f" (+{cfg.data.val_episodes} held out)" if cfg.data.val_episodes else ""
    what = f"has {have} episodes" if have else "missing"
    print(f"dataset {path} {what}: collecting up to {cfg.num_demos}{held} demonstrations of "
          f"{cfg.task} at {cfg.data.image_size} px in {worlds} worlds ({cfg.expert} expert)")
    env = make_env(cfg.task, num_worlds=worlds, image_size=cfg.data.image_size, tactile=True, render=True,
                   episode_steps=cfg.data.collect_steps, physics=cfg.physics)
    collect_lib.collect(env, path, n, seed=cfg.train.seed, expert=cfg.data.expert,
                        noise_share=cfg.data.aim_noise_share)
    return path


def load_data(cfg: TrainConfig, path: str, normalizer=None):
    """(host Dataset, Normalizer, DeviceDataset of the training episodes on the default device).

    With `data.saliency_source = "nodes"` the dataset's dense contacts are replaced by the 44
    FK-placed tactile nodes (`data.lerobot.with_node_contacts`) before anything else reads it.

    The last `data.val_episodes` episodes are held out (`heldout_dataset`); the normalizer (when
    not given) is fitted on the training episodes only.
    """
    from rgbs_jax.data import fit_normalizer, load_dataset
    from rgbs_jax.data.normalizer import DEFAULT_KEYS
    ds = load_dataset(path)
    if cfg.data.saliency_source == "nodes":  # saliency from the 44 FK-placed tactile nodes
        from rgbs_jax.data.lerobot import with_node_contacts
        ds = with_node_contacts(ds)
    h, w = ds.schema.image_size
    if (h, w) != (cfg.data.image_size, cfg.data.image_size):
        raise ValueError(f"dataset {path} has images of {h}x{w} px but config field "
                         f"data.image_size={cfg.data.image_size}")
    if ds.schema.task != cfg.task:
        raise ValueError(f"dataset {path} holds task {ds.schema.task!r} but config field task={cfg.task!r}")
    n_train = ds.num_episodes - cfg.data.val_episodes
    if n_train < 1:
        raise ValueError(f"config field data.val_episodes={cfg.data.val_episodes} leaves no training "
                         f"episode: dataset {path} has {ds.num_episodes}")
    if normalizer is None:
        end = int(ds.episode_ends[n_train - 1])
        normalizer = fit_normalizer({k: ds.data[k][:end] for k in DEFAULT_KEYS if k in ds.data},
                                    min_range={"proprio": cfg.data.proprio_min_range,
                                               "tactile": cfg.data.tactile_min_range})
    dd = _device_dataset(cfg, ds, np.arange(n_train))
    return ds, normalizer, dd


def _device_dataset(cfg: TrainConfig, ds, episodes):
    from rgbs_jax.data import make_device_dataset
    pc = cfg.policy_config
    keys = DEVICE_KEYS + tuple(k for k in OPTIONAL_DEVICE_KEYS if k in ds.data)
    # ACT trains on every frame as the original (its L1 masks the padded chunk end); DP / BC-MLP
    # keep diffusion_policy's pad_after = n_action_steps - 1
    pad_after = pc.action_horizon - 1 if cfg.policy.head == "act" else None
    return make_device_dataset(ds, n_obs_steps=pc.obs_horizon, horizon=pc.action_horizon,
                               n_action_steps=pc.n_action_steps, episodes=episodes, keys=keys,
                               pad_after=pad_after)


def heldout_dataset(cfg: TrainConfig, ds):
    """DeviceDataset of the held-out episodes (the last `data.val_episodes`), or None."""
    n = cfg.data.val_episodes
    if n == 0:
        return None
    return _device_dataset(cfg, ds, np.arange(ds.num_episodes - n, ds.num_episodes))


def _read_run_json(path: str, what: str):
    """A run directory's JSON side file, or None (warned) if it is unreadable."""
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        return None
    except (ValueError, UnicodeDecodeError) as e:
        print(f"warning: {path} is damaged ({e}); it is rewritten from {what}")
        return None


def _check_same_run(run_dir: str, cfg: TrainConfig, latest: int | None) -> None:
    """Refuses to resume a run whose stored config differs from `cfg` (ValueError naming fields).

    With a checkpoint, the config stored in that (checksum-verified) checkpoint is the reference
    and a damaged or edited config.json is only reported (it is rewritten); without one, a
    readable config.json is the reference."""
    path = os.path.join(run_dir, "config.json")
    side = _read_run_json(path, "the latest checkpoint" if latest is not None else "the requested config")
    if latest is not None:
        step_dir = os.path.join(run_dir, ckpt.CHECKPOINT_DIR, str(latest))
        ckpt.verify(step_dir)
        old = ckpt.read_config_dict(step_dir)
        diffs = [] if side is None else config_diffs(side, old) + [
            f"{sec}.{k} is not in the checkpoint's config" for sec, v in side.items() if isinstance(v, dict)
            for k in v if k not in (old.get(sec) or {})]
        if diffs:
            print(f"warning: {path} differs from checkpoint {latest}'s config ({'; '.join(diffs)}); "
                  f"checking against the checkpoint's, and rewriting it")
    elif side is None:
        return
    else:
        old = side
    diffs = config_diffs(resolve_stored(old), cfg.to_dict())
    if diffs:
        raise ValueError(f"run directory {run_dir} holds a run with a different config ({'; '.join(diffs)}); "
                         f"use another name, or --fresh to start over")


_BUILD_CACHE: dict = {}


def _build_key(cfg: TrainConfig, mesh: Mesh) -> str:
    d = cfg.to_dict()
    for k in ("name", "runs_dir", "eval"):
        d.pop(k)
    d["data"].pop("dataset")
    for k in ("log_every", "save_every", "keep", "best_by", "eval_every", "open_loop_every",
              "open_loop_windows"):
        d["train"].pop(k)
    return json.dumps([d, [str(x) for x in mesh.devices.flat]], sort_keys=True)


def _build(cfg: TrainConfig, dd, normalizer, mesh: Mesh, seeds=None):
    """(Policy, initial TrainState on the host, compiled step), memoized per process.

    The initial state depends only on the config (seed included) and the observation shapes, and
    the compiled step on the config and the mesh, so repeated runs in one process (tests,
    benchmarks, sweeps) initialise and compile once. The host copy is never donated. With
    `seeds`, the state is those seeds' stacked on a leading axis (`seed_states`) and the step
    takes a step of all of them (`make_seeds_step`).
    """
    from rgbs_jax.policy import Policy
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


def train(cfg: TrainConfig, *, resume: bool = True, fresh: bool = False, stop_after: int | None = None,
          progress: bool = True, run_eval: bool = True, export: bool = True,
          eval_overrides: dict | None = None, devices=None) -> dict:
    """Runs the experiment: dataset, training with checkpoints, evaluation, export.

    Args:
      cfg: the resolved TrainConfig.
      resume: continue from the last checkpoint of an existing run directory (else refuse one
        holding checkpoints).
      fresh: move an existing run directory aside (to `<run>.old-<time>`) and start over.
      stop_after: stop after this many total steps (tests; the schedule still spans train.steps).
      run_eval: evaluate normal / occluded after training (`rgbs_jax.evaluate`).
      export: write `<run>/policy.rgbs` through `rgbs_jax.export` when that module exists.
      eval_overrides: EvalConfig field overrides for the final evaluation.
      devices: devices of the mesh (default: all).

    Returns:
      {"run_dir", "step", "loss", "steps_per_s", "eval" (results or None)}.
    """
    return _train_runs([cfg], stacked=False, resume=resume, fresh=fresh, stop_after=stop_after,
                       progress=progress, run_eval=run_eval, export=export, eval_overrides=eval_overrides,
                       devices=devices)[0]


def seed_configs(cfg: TrainConfig, seeds) -> list[TrainConfig]:
    """The config of each seed of `cfg`: train.seed = s and the name `<name>_seed<s>`."""
    seeds = [int(x) for x in seeds]
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"seeds must be distinct ints >= 0, at least one; got {seeds}")
    return [dataclasses.replace(cfg, name=f"{cfg.name}_seed{x}", train=dataclasses.replace(cfg.train, seed=x))
            for x in seeds]


def train_seeds(cfg: TrainConfig, seeds, *, resume: bool = True, fresh: bool = False,
                stop_after: int | None = None, progress: bool = True, run_eval: bool = True,
                export: bool = True, eval_overrides: dict | None = None, devices=None) -> list[dict]:
    """`train` for K seeds of one config in one program: the K TrainStates (parameters, Adam
    state, EMA, sampling key) carry a leading seed axis and one compiled step takes a step of
    every seed (`make_seeds_step`, a `jax.vmap` of the training step), each on its own batches
    of the shared device dataset. Every seed is an ordinary run directory
    (`seed_configs`: `<runs_dir>/<name>_seed<s>`, its own config.json, metrics, checkpoints,
    evaluation and policy.rgbs), loadable, evaluable and exportable on its own; seed s starts from
    exactly the state of `train` with train.seed = s. The open-loop error uses the first seed's
    windows for all. Periodic and final evaluations evaluate the K policies in one batched
    rollout (`evaluate.evaluate_policies`).

    Resume: the seeds restart together from the last step that all of them have committed (a
    kill between the K checkpoint writes leaves some seeds one save ahead; their existing
    checkpoints are kept, not written again). Returns one `train` result per seed.
    """
    return _train_runs(seed_configs(cfg, seeds), stacked=True, resume=resume, fresh=fresh,
                       stop_after=stop_after, progress=progress, run_eval=run_eval, export=export,
                       eval_overrides=eval_overrides, devices=devices)


def _common_start(cfgs: list[TrainConfig], latest: list) -> int | None:
    """The step K runs resume from together: the last one committed by all (None: start over,
    also when they share none; the steps a run already holds are not written again)."""
    if len(cfgs) == 1:
        return latest[0]
    if all(x is None for x in latest):
        return None
    committed = [set(ckpt.committed_steps(c.run_dir)) for c in cfgs]
    common = set.intersection(*committed)
    if not common:  # e.g. killed between the seeds' first checkpoint writes
        where = ", ".join(f"{c.run_dir}: {sorted(s) or 'none'}" for c, s in zip(cfgs, committed))
        print(f"note: the seeds' run directories share no committed checkpoint step ({where}): all seeds "
              f"start over from step 0 (the checkpoints there are kept, not written again)")
        return None
    return max(common)


def _train_runs(cfgs: list[TrainConfig], *, stacked: bool, resume: bool, fresh: bool,
                stop_after: int | None, progress: bool, run_eval: bool, export: bool,
                eval_overrides: dict | None, devices) -> list[dict]:
    """The training job of `train` (one run, `stacked` False) and `train_seeds` (K runs of
    one config differing in train.seed, `stacked` True: one state with a seed axis)."""
    from tqdm import tqdm

    from rgbs_jax.metrics import MetricsLogger, plot_curves

    cfg = cfgs[0]  # everything but the name and the seed is the same for all
    run_dirs = [c.run_dir for c in cfgs]
    n_runs = len(cfgs)
    if fresh:
        for run_dir in run_dirs:
            if os.path.exists(run_dir):
                aside = f"{run_dir}.old-{time.strftime('%Y%m%d-%H%M%S')}"
                os.replace(run_dir, aside)
                print(f"moved the old run to {aside}")
    latest = [ckpt.latest_step(d) for d in run_dirs]
    for run_dir, last in zip(run_dirs, latest):
        if last is not None and not resume:
            raise FileExistsError(f"run directory {run_dir} has checkpoints (last step {last}); "
                                  f"resume it, or pass --fresh")
    for c, last in zip(cfgs, latest):
        _check_same_run(c.run_dir, c, last)
    start_step = _common_start(cfgs, latest)
    for c in cfgs:
        os.makedirs(c.run_dir, exist_ok=True)
        ckpt.write_json_atomic(os.path.join(c.run_dir, "config.json"), c.to_dict())
    if jax.process_index() == 0:  # the command, commit and device of this job (provenance.json)
        provenance.record(run_dirs, "train", resumed_from=start_step, seeds=[c.train.seed for c in cfgs])

    mesh = make_mesh(devices)
    n_dev = mesh.devices.size
    if cfg.train.batch_size % n_dev:
        raise ValueError(f"config field train.batch_size={cfg.train.batch_size} must be divisible by "
                         f"the number of devices ({n_dev})")
    normalizer = None
    if start_step is not None:  # the checkpoint's copy (verified); normalizer.json is a copy of it
        from rgbs_jax.data.normalizer import Normalizer
        stored = [ckpt.read_normalizer_dict(os.path.join(d, ckpt.CHECKPOINT_DIR, str(start_step)))
                  for d in run_dirs]
        if any(x != stored[0] for x in stored[1:]):
            raise ValueError(f"the seeds' checkpoints at step {start_step} hold different normalizers "
                             f"(different datasets?): {run_dirs}")
        normalizer = Normalizer.from_dict(stored[0])
        for d in run_dirs:
            side = _read_run_json(os.path.join(d, "normalizer.json"), f"checkpoint {start_step}")
            if side is not None and side != stored[0]:
                print(f"warning: {d}/normalizer.json differs from checkpoint {start_step}'s normalizer; "
                      f"it is rewritten from the checkpoint")
    from rgbs_jax.pretrain import ensure_rgb_init
    ensure_rgb_init(cfg)  # a missing default trunk of rgb_init is made first
    path = ensure_dataset(cfg)
    ds, normalizer, dd = load_data(cfg, path, normalizer)
    for d in run_dirs:
        ckpt.write_json_atomic(os.path.join(d, "normalizer.json"), normalizer.to_dict())
    dd, normalizer = replicate(dd, mesh), replicate(normalizer, mesh)
    heldout = heldout_dataset(cfg, ds)
    open_loop = None
    if cfg.train.open_loop_every:
        open_loop = OpenLoop(cfg, dd, heldout, normalizer, mesh)

    seeds = [c.train.seed for c in cfgs] if stacked else None
    policy, init_host, step_fn = _build(cfg, dd, normalizer, mesh, seeds)
    state = replicate(init_host, mesh)
    if start_step is None and cfg.policy.fusion == "clip" and cfg.train.clip_pretrain_steps:
        # stage 1 (App. D); a resumed run's checkpoint already holds the frozen encoders
        clip_vars = pretrain_vtclip(cfgs, dd, heldout, normalizer, progress=progress)
        state = replicate(graft_pretrained_vtclip(state, clip_vars, stacked), mesh)
    mgrs = [ckpt.manager(d) for d in run_dirs]
    start = 0
    if start_step is not None:
        if stacked:  # each seed's state, restored into one seed's structure, then stacked
            target = unstack_state(state, 0)
            state = replicate(stack_states([
                ckpt.restore_train_state(m, start_step, target, check=start_step != last)
                for m, last in zip(mgrs, latest)]), mesh)
        else:
            state = ckpt.restore_train_state(mgrs[0], start_step, state, check=False)  # verified above
        start = start_step
        ahead = [d for d, last in zip(run_dirs, latest) if last != start_step]
        print(f"resumed {', '.join(run_dirs)} from step {start}"
              + (f" ({', '.join(ahead)} had later checkpoints: kept)" if ahead else ""))

    def of_run(tree, i):
        return jax.tree_util.tree_map(lambda x: x[i], tree) if stacked else tree

    committed = [set(ckpt.committed_steps(d)) for d in run_dirs]
    loggers = ([MetricsLogger(d, resume_step=start) for d in run_dirs] if jax.process_index() == 0
               else [None] * n_runs)
    end = cfg.train.steps if stop_after is None else min(stop_after, cfg.train.steps)
    cfg_dicts, norm_dict = [c.to_dict() for c in cfgs], normalizer.to_dict()
    what = f"{n_runs} seeds ({', '.join(str(c.train.seed) for c in cfgs)}) of " if stacked else ""
    print(f"training {what}{cfg.name}: {cfg.policy.head} + {cfg.policy.fusion}, {end - start} steps of batch "
          f"{cfg.train.batch_size} on {n_dev} {jax.default_backend()} device(s); run dir "
          f"{', '.join(run_dirs)}")
    eval_cache: dict = {}
    logged_success_at = None  # the last step whose closed-loop success is in metrics.csv
    bar = tqdm(total=end, initial=start, disable=not progress, dynamic_ncols=True, desc="train")
    pending, t0, steps_done, postfix = [], None, 0, {}
    last_loss = np.full((n_runs,), np.nan)

    def mean_pending():  # (K,) mean loss per run over the steps since the last log
        return np.mean(np.reshape(jax.device_get(pending), (len(pending), n_runs)), axis=0)

    for i in range(start, end):
        state, m = step_fn(state, dd, normalizer)
        pending.append(m["train/loss"])
        k = i + 1
        if t0 is None:  # exclude compilation from steps/s
            jax.block_until_ready(m["train/loss"])
            t0, steps_done = time.perf_counter(), 0
        else:
            steps_done += 1
        bar.update(1)
        measure_open_loop = open_loop is not None and k % cfg.train.open_loop_every == 0
        if k % cfg.train.log_every == 0 or k == end or measure_open_loop:
            host = jax.device_get(m)
            last_loss = mean_pending()
            elapsed = time.perf_counter() - t0
            pending = []
            ols = [None] * n_runs
            if measure_open_loop:
                t_ol = time.perf_counter()
                ols = [open_loop(variables_of(of_run(state.ema, r), of_run(state.extra, r))) for r in range(n_runs)]
                postfix.update(_open_loop_postfix(ols[0]))
                t0 += time.perf_counter() - t_ol  # steps/s counts training only
            for r in range(n_runs):
                vals = {n: float(np.asarray(v).reshape(-1)[r] if stacked else v) for n, v in host.items()}
                vals["train/loss_mean"] = float(last_loss[r])
                if steps_done:
                    vals["train/steps_per_s"] = steps_done / max(elapsed, 1e-9)
                if ols[r] is not None:
                    vals.update(ols[r])
                if loggers[r] is not None:
                    loggers[r].log(k, vals)
            postfix["loss"] = "/".join(f"{x:.4f}" for x in last_loss)
            bar.set_postfix(postfix)
        evaluate_now = cfg.train.eval_every > 0 and k % cfg.train.eval_every == 0
        if evaluate_now and k == cfg.train.steps and run_eval and cfg.train.best_by != "success":
            evaluate_now = False  # the final evaluation below measures this step (and logs it)
        if k % cfg.train.save_every == 0 or k == end or evaluate_now:
            loss_for_best = mean_pending() if pending else last_loss
            ema_vars = [variables_of(of_run(state.ema, r), of_run(state.extra, r)) for r in range(n_runs)]
            success = [None] * n_runs
            if evaluate_now:
                t_ev = time.perf_counter()
                success = _periodic_eval(cfgs, ema_vars, normalizer, k, eval_overrides, loggers, eval_cache)
                logged_success_at = k
                t0 += time.perf_counter() - t_ev
                postfix["success"] = "/".join(f"{x:.2f}" for x in success)
                bar.set_postfix(postfix)
            for r in range(n_runs):
                if k in committed[r]:  # written before a kill that stopped the other seeds' writes
                    continue
                ckpt.save(mgrs[r], k, of_run(state, r), ema_vars[r], cfg_dicts[r], norm_dict,
                          loss=float(loss_for_best[r]), success=success[r])
                ckpt.prune(mgrs[r], cfg.train.keep, cfg.train.best_by)
                if loggers[r] is not None:
                    loggers[r].flush()
    bar.close()
    for lg in loggers:
        if lg is not None:
            lg.close()
    sps = steps_done / (time.perf_counter() - t0) if t0 is not None and steps_done else float("nan")
    step = int(np.asarray(jax.device_get(state.step)).reshape(-1)[0])
    outs = [{"run_dir": d, "step": step, "loss": float(last_loss[r]), "steps_per_s": sps, "eval": None}
            for r, d in enumerate(run_dirs)]
    if step < cfg.train.steps:
        print(f"stopped at step {step} of {cfg.train.steps} (resume to continue)")
        return outs
    if run_eval:
        from rgbs_jax import evaluate as evaluate_lib
        # the periodic evaluations' env and compiled rollout serve the final one (same settings)
        evals = evaluate_lib.evaluate_runs(run_dirs, cache=eval_cache or None, **(eval_overrides or {}))
        for out, ev in zip(outs, evals):
            out["eval"] = ev
            if jax.process_index() == 0 and ev.get("step") == step != logged_success_at:
                with MetricsLogger(out["run_dir"]) as final_log:
                    final_log.log(step, {f"eval/success_{c}": v for c, v in ev["success"].items()})
    if jax.process_index() == 0:
        for d in run_dirs:
            curves = plot_curves(d)
            if curves and progress:
                print(f"learning curves in {curves}")
    if export:
        for d in run_dirs:
            export_run(d)
    return outs


class OpenLoop:
    """Open-loop action error of the EMA weights on fixed training and held-out windows
    (`make_open_loop_error`), built and compiled once per run; calling it returns the `val/*`
    metrics: open_loop_mae_{train,heldout}, open_loop_mse_..., mean_action_mae_... and
    hold_action_mae_... (the baselines) and, for a policy that reads touch, touch_effect_... (on
    windows with a contact; left out when the split has none); encoder_alive_units_... of
    encoder_units for a fusion with an image encoder.

    When the dataset holds the touch expert's "correction" array, also the same on the decision
    windows (`diagnostics.dd_decision_windows`: the n_action_steps windows up to each frame at
    which the expert accepted or corrected a grasp from touch, with a contact), up to
    open_loop_windows of them per split in one more batch: for each of decision_correct and
    decision_accept, open_loop_mae_<set>_..., hold_action_mae_<set>_..., <set>_windows_... and
    touch_effect_<set>_... (left out where the split has none)."""

    def __init__(self, cfg: TrainConfig, dd, heldout, normalizer, mesh: Mesh):
        self.fn = make_open_loop_error(cfg)
        n, seed = cfg.train.open_loop_windows, cfg.train.seed
        self.splits = {"train": dd} if heldout is None else {"train": dd, "heldout": replicate(heldout, mesh)}
        self.ids = {k: replicate(jnp.asarray(open_loop_window_ids(d, n, seed + j)), mesh)
                    for j, (k, d) in enumerate(self.splits.items())}
        self.decisions = {}  # split -> (ids (n,), {set: (n,) bool}): `diagnostics.decision_batch`
        from rgbs_jax import diagnostics
        if "correction" in dd.data and cfg.task in diagnostics.DECISION_SPECS:
            spec = diagnostics.decision_spec(cfg.task)
            for j, (k, d) in enumerate(self.splits.items()):
                ids, masks = diagnostics.decision_batch(d, spec, n, seed + j)
                if masks is not None:
                    self.decisions[k] = (replicate(jnp.asarray(ids), mesh), masks)
        self.mean = replicate(mean_action(dd, normalizer), mesh)  # the training set's mean action
        self.normalizer = normalizer
        self.rng = replicate(jax.random.PRNGKey(seed + 7), mesh)

    def __call__(self, variables) -> dict:
        from rgbs_jax.diagnostics import summarize
        out = {}
        for split, d in self.splits.items():
            m = jax.device_get(self.fn(variables, d, self.normalizer, self.ids[split], self.mean, self.rng))
            out[f"val/open_loop_mae_{split}"] = float(m["mae"])
            out[f"val/open_loop_mse_{split}"] = float(m["mse"])
            out[f"val/mean_action_mae_{split}"] = float(m["mean_mae"])
            out[f"val/mean_action_mse_{split}"] = float(m["mean_mse"])
            out[f"val/hold_action_mae_{split}"] = float(m["hold_mae"])
            if "alive_units" in m:
                out[f"val/encoder_alive_units_{split}"] = float(m["alive_units"])
                out["val/encoder_units"] = float(m["units"])
            if "touch_effect" in m and int(m["contact_windows"]) > 0:
                out[f"val/touch_effect_{split}"] = float(m["touch_effect"])
            if split in self.decisions:
                ids, masks = self.decisions[split]
                m = jax.device_get(self.fn(variables, d, self.normalizer, ids, self.mean, self.rng))
                for name, mask in masks.items():
                    r = summarize(m, mask)
                    if r["windows"]:
                        out[f"val/decision_{name}_windows_{split}"] = float(r["windows"])
                        out[f"val/open_loop_mae_decision_{name}_{split}"] = r["mae"]
                        out[f"val/hold_action_mae_decision_{name}_{split}"] = r["hold_mae"]
                        if r.get("contact_windows"):
                            out[f"val/touch_effect_decision_{name}_{split}"] = r["touch_effect"]
        return out


def _open_loop_postfix(ol: dict) -> dict:
    """Progress-bar fields: open-loop MAE / mean-action MAE per split, live encoder units."""
    out = {}
    for split, short in (("train", "ol"), ("heldout", "ol_val")):
        if f"val/open_loop_mae_{split}" in ol:
            out[short] = f"{ol[f'val/open_loop_mae_{split}']:.3f}/{ol[f'val/mean_action_mae_{split}']:.3f}"
    if "val/encoder_alive_units_train" in ol:
        out["alive"] = f"{ol['val/encoder_alive_units_train']:.0f}/{ol['val/encoder_units']:.0f}"
    return out


def _periodic_eval(cfgs: list[TrainConfig], ema_vars: list, normalizer, step: int, eval_overrides, loggers,
                   cache) -> list[float]:
    """Closed-loop success (mean over conditions) of each run's EMA weights during training, all
    runs in one rollout (`evaluate_policies`); the env and its compiled rollout are built once
    per job (`cache`). Logged as eval/success_<condition>."""
    from rgbs_jax import evaluate as evaluate_lib
    kw = {**(eval_overrides or {}), "progress": False}  # the final evaluation's settings: it reuses `cache`
    loadeds = [ckpt.LoadedPolicy(config=c, policy_config=c.policy_config, variables=v, normalizer=normalizer,
                                 step=step, path=c.run_dir) for c, v in zip(cfgs, ema_vars)]
    results = evaluate_lib.evaluate_policies(loadeds, cache=cache, **kw)
    for res, logger in zip(results, loggers):
        if logger is not None:
            logger.log(step, {f"eval/success_{c}": v for c, v in res.success.items()})
    return [float(np.mean(list(res.success.values()))) for res in results]


def export_run(run_dir: str) -> str | None:
    """`<run>/policy.rgbs` via `rgbs_jax.export.export_checkpoint` (the latest checkpoint) if that
    module exists."""
    try:
        from rgbs_jax import export as export_lib
    except ImportError:
        print("rgbs_jax.export is not available: skipping the export of policy.rgbs")
        return None
    out = os.path.join(run_dir, "policy.rgbs")
    export_lib.export_checkpoint(run_dir, out)
    print(f"exported {out}")
    return out


# ----------------------------------------------------------------------------- CLI

def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.train", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", help="experiment file (.toml / .json), e.g. train/pick_place_dp.toml")
    p.add_argument("--preset", choices=PRESETS,
                   help="base layer (default: the file's, else 'paper' on a GPU and 'cpu' without one)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a field, e.g. --set policy.head=act --set train.steps=1000")
    p.add_argument("--name", help="run name (= --set name=...)")
    p.add_argument("--runs-dir", help="where runs go (default runs/)")
    p.add_argument("--steps", type=int, help="= --set train.steps=N")
    p.add_argument("--eval-episodes", type=int,
                   help="evaluate on the first N evaluation states (= --set eval.episodes=N)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run (the default when its directory has checkpoints)")
    p.add_argument("--fresh", action="store_true", help="move an existing run directory aside first")
    p.add_argument("--no-eval", action="store_true", help="skip the final evaluation")
    p.add_argument("--no-export", action="store_true", help="skip writing policy.rgbs")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--seeds", type=int, nargs="+", metavar="S",
                   help="train these seeds of the config together in one program (one vmapped step), each in "
                   "its own run directory <name>_seed<S>, evaluated together at the end")
    return p.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    sets = list(args.sets)
    for flag, key in ((args.name, "name"), (args.runs_dir, "runs_dir"), (args.steps, "train.steps"),
                      (args.eval_episodes, "eval.episodes")):
        if flag is not None:
            sets.append(f"{key}={json.dumps(flag)}")
    default = "paper"
    if args.preset is None and jax.default_backend() == "cpu":
        default = "cpu"
    cfg = load_config(args.preset, args.config, sets, default_preset=default)
    if args.preset is None and default == "cpu" and cfg.preset == "cpu":
        print("no GPU found: using the CPU preset (tiny images and model; --preset paper to override)")
    return cfg


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        cfg = config_from_args(args)
    except (ValueError, TypeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.print_config:
        print(cfg.to_json())
        return 0
    kw = dict(resume=True, fresh=args.fresh, progress=not args.no_progress, run_eval=not args.no_eval,
              export=not args.no_export)
    if args.seeds:
        try:
            seed_configs(cfg, args.seeds)
        except ValueError as e:
            print(f"error: --seeds: {e}", file=sys.stderr)
            return 2
    with provenance.cli_command("rgbs_jax.train", argv):  # recorded in <run>/provenance.json
        outs = train_seeds(cfg, args.seeds, **kw) if args.seeds else [train(cfg, **kw)]
    for out in outs:
        if math.isfinite(out["loss"]):
            print(f"done: {out['run_dir']} at step {out['step']} (loss {out['loss']:.4f}, "
                  f"{out['steps_per_s']:.2f} steps/s)")
        else:  # nothing left to train: the run was complete already
            print(f"done: {out['run_dir']} was complete at step {out['step']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
