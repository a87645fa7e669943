"""Can an RGB-S encoder read its saliency channel? ``python -m rgbs_jax.bench.saliency_readout``.

Two measurements on a collected dataset (`rgbs_jax.collect`):

``maps`` (`contact_map_stats`): the saliency maps the stored dense contacts give under a
`SaliencyConfig` (the trainer's renderer, `rgbs_jax.observation.window_saliency`'s call): over
the frames with a contact, the per-camera peak of the map (median, quartiles), the largest
contact force per frame, and the share of the pixels above 0.1. This is what `saliency.gamma` /
`f_limit` / the sigmas are chosen by (bench/raw/2026-12-18-cpu-session20/d-pretrain/NOTES.md).

``probe`` (`blob_probe`): a supervised read-out that does not involve the policy. Each sample is
a real demonstration frame (camera 0, centre crop of the policy's size) with one Gaussian blob
S = a exp(-d^2 / 2 sigma^2) at a uniformly random pixel; the target is the blob's centre (u, v)
scaled to [-1, 1]. The RGB says nothing about the target, so the mean predictor's MSE is 1/3 (the
variance of U(-1, 1)); only a network that reads S goes lower. The network is the CPU preset's
RGB-S encoder (`ImageEncoder(mode="early")`: width-16 GroupNorm ResNet-18, 8 spatial-softmax
keypoints, 16 features) with its saliency stem weights at exactly zero (the paper's Eq. 4), plus
a linear read-out; the trunk starts from random weights or from a pretrained trunk
(`rgbs_jax.pretrain`, grafted as `FusionConfig.rgb_init` does). Adam 1e-3, batch 32; test MSE on
256 fresh samples. Promoted from bench/raw/2026-12-17-cpu-session15/saliency_learnability.py.

    python -m rgbs_jax.bench.saliency_readout maps --dataset runs/data/pick_place_64px.zarr
    python -m rgbs_jax.bench.saliency_readout probe --dataset D --trunk random --amp 0.15 --sigma 1.1
    python -m rgbs_jax.bench.saliency_readout probe --dataset D --trunk runs/pretrained/trunk_w16_group_64px
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np

MEAN_PREDICTOR_MSE = 1.0 / 3.0


def contact_map_stats(
    dataset, saliency, image_size: int | None = None, max_frames: int = 4000, batch: int = 64
) -> dict:
    """Statistics of the saliency maps of `dataset`'s stored contacts under `saliency`.

    Args:
      dataset: a `rgbs_jax.data.Dataset` with contact_pos / contact_mag / contact_mask.
      saliency: the `SaliencyConfig` to render with.
      image_size: map side (default: the dataset's image size).
      max_frames: at most this many frames with a contact (evenly spaced) are rendered.

    Returns:
      dict: frames_with_contact (share), per-camera map peak over those frames (median, p25,
      p75), peak where the camera sees a contact, max contact force per frame (median, N),
      the dense contact force (median over active points, N), pixels above 0.1 (median share).
    """
    import jax  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    from rgbs_jax.observation import window_saliency  # pylint: disable=import-outside-toplevel

    d = dataset.data
    size = image_size or int(d["rgb"].shape[2])
    mask = np.asarray(d["contact_mask"], bool) & (np.asarray(d["contact_mag"]) > 0)
    touch = np.flatnonzero(mask.any(-1))
    if touch.size == 0:
        raise ValueError("the dataset has no frame with an active contact")
    pick = touch[np.linspace(0, touch.size - 1, min(max_frames, touch.size)).astype(int)]
    episode = np.searchsorted(dataset.episode_ends, pick, side="right")
    cams = {k: np.asarray(dataset.episodes[k], np.float32)[episode] for k in ("K", "R", "t")}

    @jax.jit
    def render(pos, mag, act, K, R, t):
        obs = {"contact_pos": pos[:, None], "contact_mag": mag[:, None], "contact_mask": act[:, None]}
        s = window_saliency(obs, {"K": K, "R": R, "t": t}, saliency, size)[:, 0]  # (B, C, H, W)
        return s.max(axis=(-1, -2)), (s > 0.1).mean(axis=(-1, -2))

    peaks, above = [], []
    for a in range(0, pick.size, batch):
        idx = pick[a : a + batch]
        sl = slice(a, a + batch)
        p, f = render(
            jnp.asarray(d["contact_pos"][idx], jnp.float32),
            jnp.asarray(d["contact_mag"][idx], jnp.float32),
            jnp.asarray(mask[idx]),
            cams["K"][sl],
            cams["R"][sl],
            cams["t"][sl],
        )
        peaks.append(np.asarray(p))
        above.append(np.asarray(f))
    peaks, above = np.concatenate(peaks), np.concatenate(above)  # (n, C)
    fmax = np.where(mask[pick], d["contact_mag"][pick], 0).max(-1)
    seen = peaks[peaks > 0]
    q = lambda x, p: float(np.percentile(x, p)) if x.size else float("nan")  # noqa: E731
    return dict(
        frames=int(d["contact_mask"].shape[0]),
        frames_with_contact=float(touch.size / mask.shape[0]),
        rendered=int(pick.size),
        image_size=size,
        saliency=dataclasses.asdict(saliency),
        sigmas_px=list(saliency.sigmas(size)),
        peak_median=q(peaks, 50),
        peak_p25=q(peaks, 25),
        peak_p75=q(peaks, 75),
        peak_where_seen_median=q(seen, 50),
        seen_share=float(seen.size / peaks.size),
        max_force_median_N=q(fmax, 50),
        max_force_p25_N=q(fmax, 25),
        max_force_p75_N=q(fmax, 75),
        point_force_median_N=q(np.asarray(d["contact_mag"])[mask], 50),
        above_0p1_share_median=q(above[peaks > 0], 50),
    )


def blobs(key, n: int, size: int, amp: float, sigma: float):
    """(n, size, size) maps with one Gaussian blob each at a uniform pixel, and its centre in [-1, 1]."""
    import jax  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    uv = jax.random.uniform(key, (n, 2), minval=0.0, maxval=size - 1.0)
    g = jnp.arange(size, dtype=jnp.float32)
    d2 = (g[None, None, :] - uv[:, 0, None, None]) ** 2 + (g[None, :, None] - uv[:, 1, None, None]) ** 2
    return amp * jnp.exp(-d2 / (2 * sigma**2)), uv / (size - 1) * 2 - 1


def blob_probe(
    frames: np.ndarray,
    *,
    amp: float,
    sigma: float,
    trunk: str = "random",
    steps: int = 1500,
    batch: int = 32,
    lr: float = 1e-3,
    width: int = 16,
    seed: int = 0,
    log_every: int = 50,
    progress: bool = False,
) -> dict:
    """Trains the zero-init RGB-S encoder + linear read-out on the blob task; returns the result.

    Args:
      frames: (N, S, S, 3) float32 RGB in [0, 1] (the policy's crops of demonstration frames).
      amp, sigma: the blob's peak and width (px).
      trunk: "random" or a `rgbs_jax.pretrain` trunk directory (its weights on R, G, B; S zero).
    """
    import flax.linen as nn  # pylint: disable=import-outside-toplevel
    import jax  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel
    import optax  # pylint: disable=import-outside-toplevel

    from rgbs_jax.models.convert import graft_resnet18  # pylint: disable=import-outside-toplevel
    from rgbs_jax.models.encoder import ImageEncoder  # pylint: disable=import-outside-toplevel

    class Probe(nn.Module):
        @nn.compact
        def __call__(self, rgb, sal):
            f = ImageEncoder(mode="early", norm="group", width=width, num_keypoints=8, feature_dim=16, name="encoder")(
                rgb, sal
            )
            return nn.Dense(2, name="readout")(f)

    frames = jnp.asarray(frames, jnp.float32)
    size = int(frames.shape[1])
    model = Probe()
    key = jax.random.PRNGKey(seed)
    sal0, _ = blobs(key, 2, size, amp, sigma)
    variables = model.init(key, frames[:2], sal0)
    source = "random"
    if trunk != "random":
        from rgbs_jax import pretrain  # pylint: disable=import-outside-toplevel

        weights, meta = pretrain.load_trunk(trunk)
        if meta["trunk"]["width"] != width:
            raise ValueError(f"trunk {trunk} has width {meta['trunk']['width']}; the probe's is {width}")
        variables, n = graft_resnet18(dict(variables), weights)
        assert n == 1, n
        source = trunk
    params = variables["params"]
    k0 = np.asarray(params["encoder"]["trunk"]["conv1"]["kernel"])
    if np.any(k0[:, :, 3] != 0):
        raise AssertionError("the saliency stem weights must start at exactly zero")
    tx = optax.adam(lr)
    opt = tx.init(params)

    def sample(k):
        k1, k2 = jax.random.split(k)
        idx = jax.random.randint(k1, (batch,), 0, frames.shape[0])
        sal, uv = blobs(k2, batch, size, amp, sigma)
        return frames[idx], sal, uv

    def loss_fn(p, rgb, sal, uv):
        return jnp.mean((model.apply({"params": p}, rgb, sal) - uv) ** 2)

    @jax.jit
    def step(p, o, k):
        loss, g = jax.value_and_grad(loss_fn)(p, *sample(k))
        u, o = tx.update(g, o, p)
        return optax.apply_updates(p, u), o, loss

    test_loss = jax.jit(lambda p, k: loss_fn(p, *sample(k)))
    bar = None
    if progress:
        from tqdm import tqdm  # pylint: disable=import-outside-toplevel

        bar = tqdm(total=steps, unit="step", desc=f"probe {source[-24:]}", file=sys.stderr)
    t0, curve = time.time(), []
    for i in range(steps):
        params, opt, loss = step(params, opt, jax.random.fold_in(key, 1000 + i))
        if (i + 1) % log_every == 0:
            test = float(np.mean([test_loss(params, jax.random.PRNGKey(10**6 + j)) for j in range(2)]))
            curve.append((i + 1, float(loss), test))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    test = float(np.mean([test_loss(params, jax.random.PRNGKey(10**6 + j)) for j in range(8)]))
    w = np.asarray(params["encoder"]["trunk"]["conv1"]["kernel"])
    first_below = next((s for s, _, t in curve if t < MEAN_PREDICTOR_MSE / 30), None)
    return dict(
        trunk=source,
        amp=amp,
        sigma=sigma,
        size=size,
        steps=steps,
        lr=lr,
        batch=batch,
        test_mse=test,
        mean_predictor_mse=MEAN_PREDICTOR_MSE,
        ratio_to_mean=test / MEAN_PREDICTOR_MSE,
        first_step_below_mean_over_30=first_below,
        curve=curve,
        seconds=round(time.time() - t0, 1),
        stem_abs_w_rgb=float(np.abs(w[:, :, :3]).mean()),
        stem_abs_w_sal=float(np.abs(w[:, :, 3]).mean()),
    )


def demo_frames(dataset, crop_ratio: float = 0.95, every: int = 3) -> np.ndarray:
    """Camera-0 frames of `dataset` (every `every`-th), centre-cropped as the policy sees them."""
    rgb = np.asarray(dataset.data["rgb"][::every, 0], np.float32) / 255.0
    size = rgb.shape[1]
    crop = int(round(crop_ratio * size))
    off = (size - crop) // 2
    return rgb[:, off : off + crop, off : off + crop]


def main(argv=None) -> int:
    from rgbs_jax.data import load_dataset  # pylint: disable=import-outside-toplevel
    from rgbs_jax.saliency.config import SaliencyConfig  # pylint: disable=import-outside-toplevel

    ap = argparse.ArgumentParser(prog="python -m rgbs_jax.bench.saliency_readout", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("maps", help="map statistics of a dataset's contacts under saliency constants")
    m.add_argument("--dataset", required=True)
    m.add_argument("--gamma", type=float, nargs="+", default=[1.0])
    m.add_argument("--f-limit", type=float, default=1.0)
    m.add_argument("--unscaled-sigma", action="store_true", help="scale_sigma_with_image=False")
    m.add_argument("--image-size", type=int, default=None)
    p = sub.add_parser("probe", help="the blob read-out probe")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--dataset", help="a collected dataset: its camera-0 demonstration frames")
    src.add_argument(
        "--rendered",
        help="a `python -m rgbs_jax.pretrain --frames` cache: its held-out "
        "scenes' camera-0 frames (when no dataset is at hand; not demonstrations)",
    )
    p.add_argument("--trunk", nargs="+", default=["random"], help="'random' and/or trunk directories")
    p.add_argument("--amp", type=float, default=0.15)
    p.add_argument("--sigma", type=float, default=1.1)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--seed", type=int, default=0)
    for a in (m, p):
        a.add_argument("--json", default=None, help="append each result as a JSON line here")
    args = ap.parse_args(argv)
    ds = load_dataset(args.dataset) if args.dataset else None
    rows = []
    if args.cmd == "maps":
        for g in args.gamma:
            cfg = SaliencyConfig(gamma=g, f_limit=args.f_limit, scale_sigma_with_image=not args.unscaled_sigma)
            rows.append(contact_map_stats(ds, cfg, args.image_size))
            print(json.dumps(rows[-1]), flush=True)
    else:
        if ds is not None:
            frames = demo_frames(ds)
        else:
            with np.load(args.rendered, allow_pickle=False) as z:
                rgb = z["rgb"][z["held_out"], 0].astype(np.float32) / 255.0
            size = rgb.shape[1]
            crop = int(round(0.95 * size))
            off = (size - crop) // 2
            frames = rgb[:, off : off + crop, off : off + crop]
        for trunk in args.trunk:
            rows.append(
                blob_probe(
                    frames, amp=args.amp, sigma=args.sigma, trunk=trunk, steps=args.steps, seed=args.seed, progress=True
                )
            )
            print(json.dumps(rows[-1]), flush=True)
    if args.json:
        with open(args.json, "a") as f:
            for r in rows:
                f.write(json.dumps(r) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
