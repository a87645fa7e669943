"""VT-CLIP stage 1 of the ``clip`` fusion (App. D): the vision and tactile encoders of every run
of a run set trained with the symmetric CLIP loss on the run's own windows (`pretrain_vtclip`),
then grafted into the policy's fusion before policy training (`graft_pretrained_vtclip`)."""

from __future__ import annotations

import os
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from rgbs_jax import checkpoint as ckpt
from rgbs_jax.config import TrainConfig
from rgbs_jax.data.loader import gather_windows, sample_batch
from rgbs_jax.metrics import MetricsLogger
from rgbs_jax.models.clip import VTClip, clip_loss, graft_vtclip, init_clip_state, make_clip_train_step, tactile_windows
from rgbs_jax.training.batch import batch_from_windows
from rgbs_jax.training.open_loop import open_loop_window_ids
from rgbs_jax.training.state import TrainState, example_batch, variables_of

VTCLIP_DIR = "vtclip"  # <run>/vtclip/: stage 1's metrics.csv, tb/ and summary.json
VTCLIP_HELDOUT_PAIRS = 256


def vtclip_model(cfg: TrainConfig) -> VTClip:
    """The stage-1 `VTClip` of a ``clip`` run: the sizes of its fusion's encoders (App. D)."""
    f = cfg.policy_config.fusion
    return VTClip(
        num_cameras=f.num_cameras,
        embed_dim=f.clip_embed_dim,
        proj_dim=f.clip_proj_dim,
        tactile_hidden=f.clip_tactile_hidden,
        norm=f.norm,
        width=f.resnet_width,
    )


def vtclip_pairs(obs: dict, window: int) -> dict:
    """Policy observations (`batch_from_windows`) -> stage-1 pairs of their current step: "rgb"
    (B, C, h, w, 3) and "tactile" (B, window, 44), the tactile history window exactly as the
    ``clip`` fusion builds it from the same observation (`models.clip.tactile_windows`).
    Only the current step is paired: the T_o steps of one window are near-duplicates, which as
    each other's negatives would only teach the encoders to tell them apart."""
    return {
        "rgb": jnp.asarray(obs["rgb"][:, -1], jnp.float32),
        "tactile": tactile_windows(jnp.asarray(obs["tactile"], jnp.float32), window)[:, -1],
    }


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
    window = cfg.policy_config.fusion.clip_tactile_window

    def fn(variables, dd, normalizer, ids):
        raw = gather_windows(dd, ids, normalizer)
        pairs = vtclip_pairs(batch_from_windows(raw, cfg, jax.random.PRNGKey(0), train=False)["obs"], window)
        zv, zt, scale = model.apply(variables, pairs["rgb"], pairs["tactile"])
        flat = pairs["tactile"].reshape(pairs["tactile"].shape[0], -1)
        same = jnp.all(jnp.abs(flat[:, None] - flat[None]) < 1e-6, axis=-1)  # (N, N) equal windows
        best = jnp.argmax(zv @ zt.T, axis=1)
        n = ids.shape[0]
        return {
            "loss": clip_loss(zv, zt, scale),
            "top1": jnp.mean(same[jnp.arange(n), best]),
            "top1_chance": jnp.mean(same),
            "loss_chance": jnp.log(jnp.float32(n)),
        }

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
    print(
        f"VT-CLIP stage 1 of {', '.join(c.name for c in cfgs)}: {steps} steps of "
        f"{cfg.train.batch_size * cfg.policy_config.obs_horizon} image-touch pairs"
    )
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
                vals[r] = {
                    "pretrain/loss": float(loss[r]),
                    "pretrain/lr": float(schedule(i)),
                    **{f"pretrain/heldout_{n}": float(v[r]) for n, v in ev.items()},
                }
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
        print(
            "VT-CLIP stage 1 done: "
            + "; ".join(
                f"{c.name}: loss {v['pretrain/loss']:.3f}"
                + (
                    f", held-out loss {v['pretrain/heldout_loss']:.3f} (log N {v['pretrain/heldout_loss_chance']:.3f}), "
                    f"top-1 {v['pretrain/heldout_top1']:.2f} (chance {v['pretrain/heldout_top1_chance']:.2f})"
                    if "pretrain/heldout_loss" in v
                    else ""
                )
                for c, v in zip(cfgs, vals)
            )
        )
    return state.variables


def graft_pretrained_vtclip(state: TrainState, clip_variables) -> TrainState:
    """`state` with stage 1's encoders in its fusion (params and EMA; BatchNorm statistics in
    `extra`): `models.clip.graft_vtclip` of `clip_variables`, in the same layout as `state` (one
    run's, or both with a leading run axis: `RunSet.from_run_axis` of `pretrain_vtclip`'s)."""

    def graft(params):
        fused = graft_vtclip(variables_of(params, state.extra)["fusion"], clip_variables)
        return {**params, "fusion": fused["params"]}, {c: v for c, v in fused.items() if c != "params"}

    params, extra_f = graft(state.params)
    ema = jax.tree_util.tree_map(jnp.copy, params)  # EMA = params at step 0; own buffers (donated)
    return state.replace(params=params, ema=ema, extra={**state.extra, "fusion": extra_f})
