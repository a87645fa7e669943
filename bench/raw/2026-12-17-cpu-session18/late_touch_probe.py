"""Session 18: why late fusion's touch effect is 2-5 normalized units (early RGB-S: 0.0001).
On the open-loop windows of a trained run: the error of the actions with touch and with touch
removed (`train.remove_touch`) against the demonstration, split by windows with / without a
contact, the range of the predictions, and what the saliency encoder's features do."""
import sys

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax import checkpoint as ckpt, train as T
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.policy import Policy

run = sys.argv[1] if len(sys.argv) > 1 else "/tmp/fresh_runs/pick_place_dp_rgbs_late_cpu_seed1"
loaded = ckpt.load_policy(run); cfg = loaded.config
ds, normalizer, dd = T.load_data(cfg, cfg.dataset_path, loaded.normalizer)
ids = jnp.asarray(T.open_loop_window_ids(dd, cfg.train.open_loop_windows, cfg.train.seed))
rng = jax.random.PRNGKey(cfg.train.seed + 7)
pol = Policy(cfg.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps))
v = loaded.variables


@jax.jit
def probe(v, ids, rng):
    raw = gather_windows(dd, ids, normalizer)
    b = T.batch_from_windows(raw, cfg, rng, train=False)
    bare = T.batch_from_windows(T.remove_touch(raw, normalizer), cfg, rng, train=False)
    a = pol.predict_full_chunk(v, b["obs"], rng)
    a0 = pol.predict_full_chunk(v, bare["obs"], rng)
    g = pol.encode(v, b["obs"]); g0 = pol.encode(v, bare["obs"])
    contact = jnp.any(raw["obs"]["contact_mask"].reshape(a.shape[0], -1), axis=1)
    return dict(a=a, a0=a0, y=b["action"], g=g, g0=g0, contact=contact,
                sal=b["obs"]["saliency"], sal0=bare["obs"]["saliency"])


o = jax.device_get(probe(v, ids, rng))
c = o["contact"]
err = np.abs(o["a"] - o["y"]).mean(axis=(1, 2)); err0 = np.abs(o["a0"] - o["y"]).mean(axis=(1, 2))
eff = np.abs(o["a"] - o["a0"]).mean(axis=(1, 2))
print(run, "windows", len(c), "with contact", int(c.sum()))
for name, m in (("contact", c), ("no contact", ~c)):
    if m.any():
        print(f"{name}: MAE with touch {err[m].mean():.4f}, without {err0[m].mean():.4f}, effect {eff[m].mean():.4f}; "
              f"|a| max {np.abs(o['a'][m]).max():.2f}, |a_without| max {np.abs(o['a0'][m]).max():.2f}")
print("saliency max with / without:", float(o["sal"].max()), float(o["sal0"].max()),
      "mean", float(o["sal"].mean()), float(o["sal0"].mean()))
d = np.abs(o["g"] - o["g0"]).reshape(-1, o["g"].shape[-1])
print("condition dims moved most (index: mean |dg|):",
      [(int(i), round(float(d[:, i].mean()), 3)) for i in np.argsort(-d.mean(0))[:8]], "of", d.shape[-1])
print("|g| mean", float(np.abs(o["g"]).mean()))

# live output units per image encoder (late fusion: the RGB encoder, then the saliency encoder)
from rgbs_jax.models.fusion import encode_with_image_features  # noqa: E402


@jax.jit
def per_encoder(v, ids, rng):
    raw = gather_windows(dd, ids, normalizer)
    b = T.batch_from_windows(raw, cfg, rng, train=False)
    _, feats = encode_with_image_features(pol.fusion, v["fusion"], b["obs"])
    return [jnp.sum(jnp.any(f > 0, axis=0)) for f in feats], [f.shape[-1] for f in feats], \
        [jnp.max(f) for f in feats]


alive, units, peak = jax.device_get(per_encoder(v, ids, rng))
print("live units per image encoder (Flax order):", [f"{int(a)}/{u} (max {float(p):.3f})"
                                                    for a, u, p in zip(alive, units, peak)])
print("encoder parameter paths:", [k for k in v["fusion"]["params"] if "encoder" in k])
