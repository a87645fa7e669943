"""The ACT head alone against the BC-MLP head on the perfect-aim demonstrations, state only (g = the
normalized proprioception, one token: ACT's memory is then [z, proprio, g] as in the full policy),
chunk 16, lr 1e-3 (warmup 100, cosine), gradient clipped at 1, batch 64, the same batches for every
variant: held-out MAE (ACT: z = 0) over the chunk, over its executed first 8 positions, and per
position. Windows as the full pipeline's: every frame for ACT (pad_after 15, padded positions masked
in the loss and left out of the errors), diffusion_policy's pad_after 7 for BC-MLP.

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session22/s22-act/head_only_positions.py DATASET STEPS [VARIANT ...]
"""
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rgbs_jax.data import storage
from rgbs_jax.data.normalizer import fit_normalizer
from rgbs_jax.models import heads

ds = storage.load_dataset(sys.argv[1], keys=("proprio", "action"))
steps = int(sys.argv[2])
norm = fit_normalizer(ds.data, keys=("proprio", "action"), min_range={"proprio": 0.2})
P = jnp.asarray(norm.normalize("proprio", ds.data["proprio"]))
A = jnp.asarray(norm.normalize("action", ds.data["action"]))
H, EXEC = 16, 8
starts, ends = ds.episode_starts, ds.episode_ends


def windows(eps, pad_after):  # (frames (N, H), is_pad (N, H)) with T_o 1
    fr, pad = [], []
    for e in eps:
        s, t = starts[e], ends[e]
        for i in range(s, t - H + 1 + pad_after):
            idx = np.arange(i, i + H)
            fr.append(np.clip(idx, s, t - 1)); pad.append(idx >= t)
    return jnp.asarray(np.asarray(fr)), jnp.asarray(np.asarray(pad))


TINY = dict(horizon=H, dim_model=32, n_heads=4, dim_feedforward=64, n_encoder_layers=2, n_decoder_layers=1,
            n_vae_encoder_layers=2, latent_dim=8)
VARIANTS = {
    "act_tiny": ("act", TINY),                                       # the CPU preset's ACT
    "act_tiny_qin": ("act", {**TINY, "decoder_input": "query_pos"}),
    "act_tiny_novae": ("act", {**TINY, "use_vae": False}),
    "act_tiny_novae_qin": ("act", {**TINY, "use_vae": False, "decoder_input": "query_pos"}),
    "bc_mlp": ("bc_mlp", dict(horizon=H, hidden_dims=(256, 256))),    # the CPU preset's BC-MLP
}
names = sys.argv[3:] or list(VARIANTS)
n_ep = len(starts)
for name in names:
    kind, kw = VARIANTS[name]
    pad_after = H - 1 if kind == "act" else EXEC - 1
    train_w, train_pad = windows(range(n_ep - 1), pad_after)
    val_w, val_pad = windows([n_ep - 1], pad_after)
    rng = np.random.default_rng(0)
    batches = jnp.asarray(rng.integers(0, len(train_w), (steps, 64)))
    head = heads.make_head(kind, heads.head_config(kind, **kw))
    g0 = P[train_w[:2, 0]][:, None]
    v = head.init(jax.random.key(0), g0, A[train_w[:2]], proprio=g0)
    tx = optax.chain(optax.clip_by_global_norm(1.0),
                     optax.adamw(optax.warmup_cosine_decay_schedule(0, 1e-3, 100, steps), weight_decay=1e-4))

    def loss_fn(p, key, w, pad):
        g = P[w[:, 0]][:, None]
        return head.loss({"params": p}, g, A[w], key, True, proprio=g,
                         action_is_pad=pad if kind == "act" else None)

    @jax.jit
    def run(params):
        def body(carry, xs):
            params, opt = carry
            k, b = xs
            (_, m), gr = jax.value_and_grad(loss_fn, has_aux=True)(params, jax.random.key(k), train_w[b], train_pad[b])
            up, opt = tx.update(gr, opt, params)
            return (optax.apply_updates(params, up), opt), m
        (params, _), ms = jax.lax.scan(body, (params, tx.init(params)), (jnp.arange(steps), batches))
        g = P[val_w[:, 0]][:, None]
        err = jnp.abs(head.sample({"params": params}, g, jax.random.key(0), proprio=g) - A[val_w])  # (N, H, A)
        keep = (~val_pad)[..., None].astype(err.dtype)
        per_pos = jnp.sum(err * keep, axis=(0, 2)) / jnp.maximum(jnp.sum(keep, axis=(0, 2)) * 0 + jnp.sum(keep[..., 0], axis=0) * err.shape[-1], 1)
        mae = jnp.sum(err * keep) / (jnp.sum(keep) * err.shape[-1])
        mae_exec = jnp.sum((err * keep)[:, :EXEC]) / (jnp.sum(keep[:, :EXEC]) * err.shape[-1])
        return mae, mae_exec, per_pos, ms

    t0 = time.time()
    mae, mae_exec, per_pos, ms = run(v["params"])
    q = [steps // 4 - 1, steps // 2 - 1, steps - 1]
    terms = " ".join(f"{k} " + "/".join(f"{float(ms[k][i]):.3f}" for i in q) for k in ("l1", "kl", "mse") if k in ms)
    print(f"{name}: held-out MAE {float(mae):.4f}, executed 8 {float(mae_exec):.4f} after {steps} steps; per position "
          f"{[round(float(x), 4) for x in per_pos]}; at steps {[i + 1 for i in q]}: {terms} ({time.time() - t0:.0f} s)",
          flush=True)
