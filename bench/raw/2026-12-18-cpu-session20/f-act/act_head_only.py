"""The ACT head alone on the CPU preset's demonstrations, state only (g = the normalized
proprioception), tiny size, chunk 16: L1 of the z = 0 prediction on held-out windows after N steps,
for learned positions initialized N(0, 0.02) (before) and N(0, 1) (torch's nn.Embedding).

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session20/f-act/act_head_only.py DATASET STEPS
"""
import sys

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
P = np.asarray(norm.normalize("proprio", ds.data["proprio"]))
A = np.asarray(norm.normalize("action", ds.data["action"]))
H = 16
starts, ends = ds.episode_starts, ds.episode_ends


def windows(eps):
    idx = [(s, t) for e in eps for s, t in [(starts[e], ends[e])] for _ in [0]]
    out = []
    for s, e in idx:
        for t in range(s, e - H + 8):
            out.append(np.clip(np.arange(t, t + H), s, e - 1))
    return np.asarray(out)


train_w, val_w = windows(range(len(starts) - 1)), windows([len(starts) - 1])
for std in (0.02, 1.0):
    cfg = heads.head_config("act", horizon=H, dim_model=32, n_heads=4, dim_feedforward=64, n_encoder_layers=2,
                            n_decoder_layers=1, n_vae_encoder_layers=2, latent_dim=8, position_init_std=std)
    head = heads.make_head("act", cfg)
    g0 = jnp.asarray(P[train_w[:2, 0]])[:, None]
    v = head.init(jax.random.key(0), g0, jnp.asarray(A[train_w[:2]]), proprio=g0)
    tx = optax.chain(optax.clip_by_global_norm(1.0), optax.adamw(optax.warmup_cosine_decay_schedule(0, 1e-3, 100, steps), weight_decay=1e-4))
    opt = tx.init(v["params"])

    @jax.jit
    def step(params, opt, key, w):
        g = jnp.asarray(P)[w[:, 0]][:, None]
        a = jnp.asarray(A)[w]
        (loss, m), gr = jax.value_and_grad(lambda p: head.loss({"params": p}, g, a, key, True, proprio=g), has_aux=True)(params)
        up, opt = tx.update(gr, opt, params)
        return optax.apply_updates(params, up), opt, m

    @jax.jit
    def val(params, w):
        g = jnp.asarray(P)[w[:, 0]][:, None]
        return jnp.mean(jnp.abs(head.sample({"params": params}, g, None, proprio=g) - jnp.asarray(A)[w]))

    params, rng = v["params"], np.random.default_rng(0)
    for k in range(steps):
        params, opt, m = step(params, opt, jax.random.key(k), jnp.asarray(train_w[rng.integers(0, len(train_w), 64)]))
        if (k + 1) % (steps // 4) == 0:
            print(f"positions N(0, {std}^2) step {k + 1}: l1 {float(m['l1']):.4f} kl {float(m['kl']):.4f} "
                  f"held-out MAE {float(val(params, jnp.asarray(val_w))):.4f}", flush=True)
