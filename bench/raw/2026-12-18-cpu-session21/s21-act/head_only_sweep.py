"""The ACT head alone against the BC-MLP head on the touch expert's demonstrations, state only
(g = the normalized proprioception, one token), chunk 16, lr 1e-3 (warmup 100, cosine), gradient
clipped at 1, batch 64: held-out MAE of the prediction (ACT: z = 0) over the whole chunk, normalized
units, after N steps, for variants that isolate what limits ACT (KL, CVAE, width).

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session21/s21-act/head_only_sweep.py DATASET STEPS [VARIANT ...]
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
H = 16
starts, ends = ds.episode_starts, ds.episode_ends


def windows(eps):  # diffusion_policy's windows (pad_after 7) with T_o 1, edge-padded
    out = []
    for e in eps:
        s, t = starts[e], ends[e]
        for i in range(s, t - H + 8):
            out.append(np.clip(np.arange(i, i + H), s, t - 1))
    return jnp.asarray(np.asarray(out))


train_w, val_w = windows(range(len(starts) - 1)), windows([len(starts) - 1])
TINY = dict(horizon=H, dim_model=32, n_heads=4, dim_feedforward=64, n_encoder_layers=2, n_decoder_layers=1,
            n_vae_encoder_layers=2, latent_dim=8)
VARIANTS = {
    "act_tiny": ("act", TINY),                                     # the CPU preset's ACT
    "act_kl1": ("act", {**TINY, "kl_weight": 1.0}),
    "act_novae": ("act", {**TINY, "use_vae": False}),
    "act_wide": ("act", {**TINY, "dim_model": 128, "n_heads": 8, "dim_feedforward": 512}),
    "act_wide_novae": ("act", {**TINY, "dim_model": 128, "n_heads": 8, "dim_feedforward": 512, "use_vae": False}),
    "bc_mlp": ("bc_mlp", dict(horizon=H, hidden_dims=(256, 256))),  # the CPU preset's BC-MLP
}
names = sys.argv[3:] or list(VARIANTS)
rng = np.random.default_rng(0)
batches = jnp.asarray(rng.integers(0, len(train_w), (steps, 64)))   # the same batches for every variant
hold = float(jnp.mean(jnp.abs(A[jnp.maximum(val_w[:, :1] - 1, 0)] - A[val_w])))
print(f"held-out windows {len(val_w)}, train {len(train_w)}; repeat-previous-action MAE {hold:.4f}", flush=True)
for name in names:
    kind, kw = VARIANTS[name]
    head = heads.make_head(kind, heads.head_config(kind, **kw))
    g0 = P[train_w[:2, 0]][:, None]
    v = head.init(jax.random.key(0), g0, A[train_w[:2]], proprio=g0)
    tx = optax.chain(optax.clip_by_global_norm(1.0),
                     optax.adamw(optax.warmup_cosine_decay_schedule(0, 1e-3, 100, steps), weight_decay=1e-4))

    def loss_fn(p, key, w):
        g = P[w[:, 0]][:, None]
        return head.loss({"params": p}, g, A[w], key, True, proprio=g)

    @jax.jit
    def run(params):
        def body(carry, xs):
            params, opt = carry
            k, w = xs
            (_, m), gr = jax.value_and_grad(loss_fn, has_aux=True)(params, jax.random.key(k), train_w[w])
            up, opt = tx.update(gr, opt, params)
            return (optax.apply_updates(params, up), opt), m
        (params, _), ms = jax.lax.scan(body, (params, tx.init(params)), (jnp.arange(steps), batches))
        g = P[val_w[:, 0]][:, None]
        mae = jnp.mean(jnp.abs(head.sample({"params": params}, g, jax.random.key(0), proprio=g) - A[val_w]))
        return mae, ms

    t0 = time.time()
    mae, ms = run(v["params"])
    q = [steps // 4 - 1, steps // 2 - 1, steps - 1]
    terms = " ".join(f"{k} " + "/".join(f"{float(ms[k][i]):.3f}" for i in q) for k in ("l1", "kl", "loss") if k in ms)
    print(f"{name}: held-out MAE {float(mae):.4f} after {steps} steps; at steps {[i + 1 for i in q]}: {terms} "
          f"({time.time() - t0:.0f} s)", flush=True)
