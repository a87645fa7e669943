"""Can the CPU preset's RGB-S encoder learn to read its saliency channel at all?

A supervised probe that does not involve the policy: each sample is a real camera frame of the
pick_place demonstrations (64 px, centre crop 61 px as the policy sees it) with one Gaussian blob
S = a exp(-d^2 / 2 sigma^2) drawn at a uniformly random pixel, and the target is the blob's centre
(u, v) scaled to [-1, 1]. The RGB carries no information about the target, so predicting the mean
gives MSE = 1/3 (the variance of U(-1, 1)); only a network that reads the saliency can go lower.

The encoder is the CPU preset's (`tiny_config`: width-16 GroupNorm ResNet-18, 8 spatial-softmax
keypoints, 16 features) with the zero-initialized saliency stem, plus a linear read-out; Adam
1e-3 (the CPU preset's learning rate), batch 32. Amplitude and sigma are swept over what the
datasets hold: a = 0.15 is the median contact peak (gamma 1, F_limit 1 N), 1.0 the binary
variant's; sigma 1.1 / 3.4 px are the paper's 4 / 12 px at 224 scaled to 64 px.

    PYTHONPATH=. python bench/raw/2026-12-17-cpu-session15/saliency_learnability.py \
        --dataset /tmp/fresh_runs/data/pick_place_64px.zarr --steps 400
"""

import argparse
import json
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from rgbs_jax.data import load_dataset
from rgbs_jax.models.encoder import ImageEncoder


class Probe(nn.Module):
    mode: str
    norm: str = "group"

    @nn.compact
    def __call__(self, rgb, sal):
        enc = ImageEncoder(mode=self.mode, norm=self.norm, width=16, num_keypoints=8, feature_dim=16)
        f = enc(rgb, sal) if self.mode != "rgb" else enc(rgb)
        return nn.Dense(2)(f)


def blobs(key, n, size, amp, sigma):
    uv = jax.random.uniform(key, (n, 2), minval=0.0, maxval=size - 1.0)
    g = jnp.arange(size, dtype=jnp.float32)
    d2 = (g[None, None, :] - uv[:, 0, None, None]) ** 2 + (g[None, :, None] - uv[:, 1, None, None]) ** 2
    return amp * jnp.exp(-d2 / (2 * sigma ** 2)), uv / (size - 1) * 2 - 1


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--json", default=None)
    ap.add_argument("--cases", nargs="*", default=None,
                    help="mode:amp:sigma[:init[:rgb[:norm]]] with init 'zero' (the paper's) or 'he' (the "
                         "saliency slice drawn like the RGB ones), rgb 'frames' or 'black' and norm "
                         "'group' (the CPU preset's) or 'batch' (frozen statistics, the pretrained path)")
    ap.add_argument("--lr", type=float, default=1e-3)
    args = ap.parse_args()
    ds = load_dataset(args.dataset)
    frames = np.asarray(ds.data["rgb"][::3, 0], np.float32) / 255  # (N, 64, 64, 3) camera 0
    off, size = (64 - 61) // 2, 61
    frames = jnp.asarray(frames[:, off:off + size, off:off + size])
    results = []
    cases = [("rgb", 1.0, 3.4)] + [("early", a, s) for a in (0.15, 1.0) for s in (1.1, 3.4)]
    if args.cases:
        cases = [tuple(c.split(":")) for c in args.cases]
    for case in cases:
        mode, amp, sigma = case[0], float(case[1]), float(case[2])
        init = case[3] if len(case) > 3 else "zero"
        rgb_kind = case[4] if len(case) > 4 else "frames"
        norm = case[5] if len(case) > 5 else "group"
        imgs = frames if rgb_kind == "frames" else jnp.zeros_like(frames)
        model = Probe(mode, norm)
        key = jax.random.PRNGKey(0)
        sal0, _ = blobs(key, 2, size, amp, sigma)
        variables = model.init(key, imgs[:2], sal0)
        params, extra = variables["params"], {k: v for k, v in variables.items() if k != "params"}
        if init == "he" and mode == "early":  # the saliency slice drawn like the RGB slices
            k = params["ImageEncoder_0"]["trunk"]["conv1"]["kernel"]
            rgb_std = jnp.std(k[:, :, :3])
            k = k.at[:, :, 3].set(rgb_std * jax.random.normal(jax.random.PRNGKey(9), k[:, :, 3].shape))
            params["ImageEncoder_0"]["trunk"]["conv1"]["kernel"] = k
        tx = optax.adam(args.lr)
        opt = tx.init(params)

        def batch(k):
            k1, k2 = jax.random.split(k)
            idx = jax.random.randint(k1, (args.batch,), 0, frames.shape[0])
            sal, uv = blobs(k2, args.batch, size, amp, sigma)
            return imgs[idx], sal, uv

        def loss_fn(p, rgb, sal, uv):
            return jnp.mean((model.apply({"params": p, **extra}, rgb, sal) - uv) ** 2)

        @jax.jit
        def step(p, o, k):
            rgb, sal, uv = batch(k)
            loss, g = jax.value_and_grad(loss_fn)(p, rgb, sal, uv)
            u, o = tx.update(g, o, p)
            return optax.apply_updates(p, u), o, loss

        t0 = time.time()
        curve = []
        for i in range(args.steps):
            params, opt, loss = step(params, opt, jax.random.PRNGKey(1000 + i))
            if (i + 1) % 50 == 0:
                curve.append((i + 1, float(loss)))
        test = [loss_fn(params, *batch(jax.random.PRNGKey(10 ** 6 + j))) for j in range(8)]
        w = params["ImageEncoder_0"]["trunk"]["conv1"]["kernel"]
        row = dict(mode=mode, amp=amp, sigma=sigma, init=init, rgb=rgb_kind, norm=norm, lr=args.lr, steps=args.steps, test_mse=float(np.mean(test)), mean_baseline=1 / 3,
                   curve=curve, seconds=round(time.time() - t0, 1),
                   stem_abs_w_rgb=float(jnp.abs(w[:, :, :3]).mean()),
                   stem_abs_w_sal=float(jnp.abs(w[:, :, 3]).mean()) if w.shape[2] == 4 else None)
        print(json.dumps(row), flush=True)
        results.append(row)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
