"""Where does touch get lost on its way to the actions? ``python -m rgbs_jax.bench.touch_pathway``.

For a trained run on the touch expert's demonstrations, on the decision windows (the windows
where touch decides the action, `rgbs_jax.diagnostics.dd_decision_windows`), every window is
encoded twice, as observed and with touch removed (`training.open_loop.remove_touch`: no
contact, all-zero saliency maps, the tactile vector of zero readings), with the run's EMA weights
and its evaluation sampler under one key. Reported (`pathway`):

- ``maps``: the saliency the encoder sees on those windows (after the centre crop): per image the
  peak, the share of pixels above 0.1, the share of images with any saliency.
- ``stages``: the relative change |h - h_bare|_1 / |h|_1 of every module output of the fusion
  (stem conv, stem GroupNorm, each ResNet stage, the keypoint logits, the keypoints, the
  pre-activation features, the encoder's ReLU output, g) and of the action chunk (the touch
  effect, mean |a - a_bare| in normalized units). It says at which layer the saliency's signal
  falls away.
- ``stem``: for an RGB-S stem, the RMS of the kernel's RGB slice (per input channel) and of its
  saliency slice, and of the loss gradient on each (DP's loss on the decision windows, averaged
  over `grad_keys` noise / timestep draws), and the same two per unit of input (the RMS of the
  normalized RGB channels and of S over the windows): a weight moves by lr x its Adam-normalized
  gradient, so the ratio of the raw gradients says nothing under Adam; the ratio of the weights
  and of the outputs (``stages``) does.
- ``g_grad``: the mean |dL/dg| on the proprio, the visual and (concat) the tactile entries of g,
  and the head's gain from g to the actions on these windows: touch effect / mean |g - g_bare|
  (how much a unit change of the condition moves the action).
- ``units``: live encoder ReLU units on the windows, and how many of the pre-activation's touch
  change falls on dead units (lost at the ReLU).
- ``keypoints``: the spatial softmax's map size and its attention's largest weight per keypoint
  (median; 1 = saturated on one cell, where a keypoint cannot move).
- ``scaled``: what the trained network downstream of the stem would do with a larger saliency
  slice: the touch effect and |g - g_bare| with the S slice multiplied by each of `scales`
  (scale 1 is the trained network). Large effects at a moderate scale mean the path can carry
  touch and the S weights are what stayed small.

    python -m rgbs_jax.bench.touch_pathway RUN_DIR [RUN_DIR ...] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def _flat_intermediates(tree, prefix=""):
    """{"a/b/c": array} of a Flax `capture_intermediates` tree (its "__call__" tuples)."""
    out = {}
    for k, v in tree.items():
        name = f"{prefix}/{k}" if prefix else str(k)
        if k == "__call__":
            out[prefix] = v[0]
        elif isinstance(v, dict) or hasattr(v, "items"):
            out.update(_flat_intermediates(v, name))
    return out


def _rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    den = np.mean(np.abs(a))
    return float(np.mean(np.abs(a - b)) / den) if den > 0 else float("nan")


def _stem_kernel_path(params) -> tuple | None:
    """Path (tuple of keys) of the 4-channel (RGB-S) stem kernel of the fusion's first
    ImageEncoder; None for a fusion without one."""

    def walk(t, path):
        if hasattr(t, "items"):
            for k, v in t.items():
                r = walk(v, path + (k,))
                if r is not None:
                    return r
        elif (
            path[-2:] == ("conv1", "kernel")
            and "trunk" in path
            and len(path) >= 3
            and path[-3] == "trunk"
            and t.ndim == 4
            and t.shape[2] == 4
        ):
            return path
        return None

    return walk(params, ())


def _get(tree, path):
    for k in path:
        tree = tree[k]
    return tree


def _set(tree, path, value):
    if not path:
        return value
    out = dict(tree)
    out[path[0]] = _set(tree[path[0]], path[1:], value)
    return out


def pathway(
    run_dir: str, dataset: str | None = None, grad_keys: int = 8, batch: int = 64, scales=(1.0, 3.0, 10.0, 30.0)
) -> dict:
    """The measurements of the module docstring for one run (dict)."""
    import jax
    import jax.numpy as jnp

    from rgbs_jax import checkpoint as ckpt
    from rgbs_jax import diagnostics
    from rgbs_jax import train as T
    from rgbs_jax.data.loader import gather_windows
    from rgbs_jax.models.encoder import normalize_rgb
    from rgbs_jax.policy import Policy
    from rgbs_jax.training.batch import batch_from_windows
    from rgbs_jax.training.open_loop import remove_touch

    loaded = ckpt.load_policy(run_dir)
    cfg = loaded.config
    path = dataset or cfg.dataset_path
    _, normalizer, dd = T.load_data(cfg, path, loaded.normalizer)
    spec = diagnostics.decision_spec(cfg.task)
    sets = diagnostics.dd_decision_windows(dd, spec)
    ids = np.concatenate([sets["correct"], sets["accept"]]).astype(np.int32)
    full, valid = diagnostics.padded(ids, batch)
    policy = Policy(cfg.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps))
    variables = loaded.variables
    rng = jax.random.PRNGKey(cfg.train.seed + 7)
    fusion = cfg.policy.fusion

    @jax.jit
    def encode_all(fv, obs):
        g, inter = policy.fusion.apply(fv, obs, train=False, capture_intermediates=True)
        return g, inter

    @jax.jit
    def act(v, obs):
        return policy.predict_full_chunk(v, obs, rng)

    def loss_fn(params, v, b, key):
        vv = Policy.with_params(v, params)
        return policy.compute_loss(vv, b, key, train=True)[0]

    grad_fn = jax.jit(jax.grad(loss_fn))

    def g_loss(g, v, b, key):
        return policy.head.loss(v["head"], g, b["action"], key, True, proprio=b["obs"]["proprio"])[0]

    g_grad_fn = jax.jit(jax.grad(g_loss))

    stem_path = _stem_kernel_path(variables["fusion"]["params"])
    stage_num, stage_den = {}, {}
    peaks, above, any_s, s_sq, rgb_sq, pix = [], [], [], 0.0, np.zeros(3), 0
    eff_sum, g_diff_sum, cnt = 0.0, 0.0, 0
    grads_sum = grads_lin = None
    gg = {"proprio": 0.0, "vis": 0.0, "tactile": 0.0}
    kp_maxatt, kp_hw = [], None
    pre_alive_any = None
    pre_diff_dead, pre_diff_all = 0.0, 0.0
    scaled = {float(s): {"effect": 0.0, "g_diff": 0.0} for s in scales}
    P, F, C = (
        cfg.policy_config.fusion.proprio_dim,
        cfg.policy_config.fusion.feature_dim,
        cfg.policy_config.fusion.num_cameras,
    )
    for i in range(0, full.size, batch):
        sel = full[i : i + batch]
        m = valid[i : i + batch]
        raw = gather_windows(dd, jnp.asarray(sel), normalizer)
        b = batch_from_windows(raw, cfg, rng, train=False)
        bb = batch_from_windows(remove_touch(raw, normalizer), cfg, rng, train=False)
        g, inter = encode_all(variables["fusion"], b["obs"])
        g0, inter0 = encode_all(variables["fusion"], bb["obs"])
        fi, fi0 = (
            _flat_intermediates(jax.device_get(inter)["intermediates"]),
            _flat_intermediates(jax.device_get(inter0)["intermediates"]),
        )
        for k in fi:
            a, a0 = np.asarray(fi[k], np.float64), np.asarray(fi0[k], np.float64)
            # per window: the leading axis is the batch (B) or B * T_o * C images
            mw = np.repeat(m, a.shape[0] // m.size) if a.shape[0] % m.size == 0 else None
            if mw is None:
                continue
            stage_num[k] = stage_num.get(k, 0.0) + float(np.abs(a - a0)[mw].sum())
            stage_den[k] = stage_den.get(k, 0.0) + float(np.abs(a)[mw].sum())
        a1, a0 = np.asarray(act(variables, b["obs"])), np.asarray(act(variables, bb["obs"]))
        e = np.abs(a1 - a0).mean(axis=(1, 2))
        eff_sum += float(e[m].sum())
        gd = np.abs(np.asarray(g) - np.asarray(g0)).mean(axis=(1, 2))
        g_diff_sum += float(gd[m].sum())
        cnt += int(m.sum())
        if "saliency" in b["obs"]:
            s = np.asarray(b["obs"]["saliency"])[m]  # (n, T_o, C, H, W)
            flat = s.reshape(-1, s.shape[-2] * s.shape[-1])
            peaks.append(flat.max(1))
            above.append((flat > 0.1).mean(1))
            any_s.append(flat.max(1) > 0)
            s_sq += float((flat**2).sum())
            pix += flat.size
            r = np.asarray(normalize_rgb(jnp.asarray(np.asarray(b["obs"]["rgb"])[m])))
            rgb_sq += (r.reshape(-1, 3) ** 2).sum(0)
        # the spatial softmax: keypoint logits' attention
        for k in fi:
            if k.endswith("spatial_softmax/keypoint_conv"):
                lg = np.asarray(fi[k])  # (N, h, w, K)
                n_, h_, w_, k_ = lg.shape
                kp_hw = (h_, w_)
                att = np.exp(lg.reshape(n_, h_ * w_, k_) - lg.reshape(n_, h_ * w_, k_).max(1, keepdims=True))
                att /= att.sum(1, keepdims=True)
                kp_maxatt.append(att.max(1).reshape(-1))
            if k.endswith("/out") and "encoder" in k:
                pre, pre0 = np.asarray(fi[k]), np.asarray(fi0[k])
                alive = (pre > 0).any(0)
                pre_alive_any = alive if pre_alive_any is None else (pre_alive_any | alive)
                d = np.abs(pre - pre0)
                pre_diff_all += float(d.sum())
                pre_diff_dead += float(d[:, ~((pre > 0) | (pre0 > 0)).any(0)].sum())
        # gradients (DP's loss on these windows, several noise / timestep draws)
        for j in range(grad_keys):
            key = jax.random.fold_in(rng, 1000 + j)
            gr = grad_fn(Policy.params_of(variables), variables, b, key)
            if stem_path is not None:
                gk = np.asarray(_get(gr["fusion"], stem_path))
                grads_sum = (gk**2) if grads_sum is None else grads_sum + gk**2
                grads_lin = gk if grads_lin is None else grads_lin + gk
            dg = np.abs(np.asarray(g_grad_fn(g, variables, b, key)))  # (B, T_o, D_g)
            gg["proprio"] += float(dg[m][..., :P].mean())
            gg["vis"] += float(dg[m][..., P : P + C * F].mean())
            if fusion == "concat":
                gg["tactile"] += float(dg[m][..., P + C * F :].mean())
        # the trained network with a larger saliency slice
        if stem_path is not None:
            k0 = _get(variables["fusion"]["params"], stem_path)
            for s in scales:
                k1 = k0.at[:, :, 3:, :].multiply(s)
                fv = {**variables["fusion"], "params": _set(variables["fusion"]["params"], stem_path, k1)}
                v1 = {**variables, "fusion": fv}
                g1, _ = encode_all(fv, b["obs"])
                g10, _ = encode_all(fv, bb["obs"])
                e1 = np.abs(np.asarray(act(v1, b["obs"])) - np.asarray(act(v1, bb["obs"]))).mean(axis=(1, 2))
                scaled[float(s)]["effect"] += float(e1[m].sum())
                scaled[float(s)]["g_diff"] += float(np.abs(np.asarray(g1) - np.asarray(g10)).mean(axis=(1, 2))[m].sum())
    nb = -(-full.size // batch)
    out = {
        "run_dir": run_dir,
        "fusion": fusion,
        "step": loaded.step,
        "rgb_init": getattr(cfg.policy_config.fusion, "rgb_init", "random"),
        "windows": {"correct": int(sets["correct"].size), "accept": int(sets["accept"].size)},
        "touch_effect": eff_sum / cnt,
        "g_abs_change": g_diff_sum / cnt,
        "head_gain": (eff_sum / g_diff_sum) if g_diff_sum > 0 else float("nan"),
        "stages": {k: stage_num[k] / stage_den[k] if stage_den[k] > 0 else float("nan") for k in stage_num},
    }
    out["g_grad"] = {k: v / (nb * grad_keys) for k, v in gg.items() if fusion == "concat" or k != "tactile"}
    if peaks:
        p, a, z = np.concatenate(peaks), np.concatenate(above), np.concatenate(any_s)
        out["maps"] = {
            "images": int(p.size),
            "share_with_saliency": float(z.mean()),
            "peak_median_where_any": float(np.median(p[z])) if z.any() else 0.0,
            "peak_p90": float(np.percentile(p, 90)),
            "above_0.1_median_where_any": float(np.median(a[z])) if z.any() else 0.0,
            "s_rms": float(np.sqrt(s_sq / pix)),
            "rgb_normalized_rms": np.sqrt(rgb_sq / (pix)).tolist(),
        }
    if stem_path is not None:
        k0 = np.asarray(_get(variables["fusion"]["params"], stem_path))
        grms = np.sqrt(grads_sum / (nb * grad_keys))
        w_rgb = float(np.sqrt(np.mean(k0[:, :, :3, :] ** 2)))
        w_s = float(np.sqrt(np.mean(k0[:, :, 3:, :] ** 2)))
        g_rgb = float(np.sqrt(np.mean(grms[:, :, :3, :] ** 2)))
        g_s = float(np.sqrt(np.mean(grms[:, :, 3:, :] ** 2)))
        # Adam moves a weight by ~lr per step where its gradient keeps its sign and hardly at all
        # where it is noise: |mean gradient| / RMS gradient over the draws, median per slice
        nk = nb * grad_keys
        cons = np.abs(grads_lin / nk) / np.maximum(np.sqrt(grads_sum / nk), 1e-30)
        out["stem_grad_consistency"] = {
            "draws": int(nk),
            "rgb_median": float(np.median(cons[:, :, :3, :])),
            "s_median": float(np.median(cons[:, :, 3:, :])),
            "noise_floor": float(1 / np.sqrt(nk)),
        }
        out["stem"] = {
            "kernel_shape": list(k0.shape),
            "w_rms_rgb_per_channel": w_rgb,
            "w_rms_s": w_s,
            "w_ratio_s_over_rgb": w_s / w_rgb,
            "grad_rms_rgb": g_rgb,
            "grad_rms_s": g_s,
            "grad_ratio_s_over_rgb": g_s / g_rgb if g_rgb > 0 else float("nan"),
        }
        if "maps" in out:
            rgb_in = float(np.sqrt(np.mean(np.asarray(out["maps"]["rgb_normalized_rms"]) ** 2)))
            out["stem"]["input_rms_rgb"] = rgb_in
            out["stem"]["input_rms_s"] = out["maps"]["s_rms"]
            out["stem"]["drive_ratio_s_over_rgb"] = (w_s * out["maps"]["s_rms"]) / (w_rgb * rgb_in)
        out["scaled"] = {
            str(s): {"touch_effect": v["effect"] / cnt, "g_abs_change": v["g_diff"] / cnt} for s, v in scaled.items()
        }
    if pre_alive_any is not None:
        out["units"] = {
            "alive": int(pre_alive_any.sum()),
            "units": int(pre_alive_any.size),
            "pre_activation_touch_change_on_dead_units": pre_diff_dead / pre_diff_all
            if pre_diff_all > 0
            else float("nan"),
        }
    if kp_maxatt:
        ma = np.concatenate(kp_maxatt)
        out["keypoints"] = {
            "map_hw": list(kp_hw),
            "max_attention_median": float(np.median(ma)),
            "max_attention_p10": float(np.percentile(ma, 10)),
            "uniform": 1.0 / (kp_hw[0] * kp_hw[1]),
        }
    return out


def format_report(r: dict) -> str:
    lines = [
        f"{r['run_dir']} ({r['fusion']}, step {r['step']}, rgb_init {r['rgb_init']}); decision windows {r['windows']}",
        f"  touch effect {r['touch_effect']:.5f}; mean |g - g_bare| {r['g_abs_change']:.5f}; head gain "
        f"{r['head_gain']:.3f}; mean |dL/dg| " + ", ".join(f"{k} {v:.2e}" for k, v in r["g_grad"].items()),
    ]
    if "maps" in r:
        m = r["maps"]
        lines.append(
            f"  maps: {m['share_with_saliency']:.2f} of {m['images']} images with saliency, peak "
            f"median {m['peak_median_where_any']:.3f}, >0.1 median {m['above_0.1_median_where_any']:.3f}, "
            f"S rms {m['s_rms']:.4f}, normalized RGB rms {np.round(m['rgb_normalized_rms'], 3).tolist()}"
        )
    if "stem" in r:
        s = r["stem"]
        lines.append(
            f"  stem {s['kernel_shape']}: w rms RGB {s['w_rms_rgb_per_channel']:.4f} S {s['w_rms_s']:.5f} "
            f"(S/RGB {s['w_ratio_s_over_rgb']:.3f}); drive S/RGB {s.get('drive_ratio_s_over_rgb', float('nan')):.5f}; "
            f"grad rms RGB {s['grad_rms_rgb']:.2e} S {s['grad_rms_s']:.2e} (S/RGB {s['grad_ratio_s_over_rgb']:.3f})"
        )
        c = r["stem_grad_consistency"]
        lines.append(
            f"  stem gradient consistency |mean| / rms over {c['draws']} draws (median per weight): RGB "
            f"{c['rgb_median']:.3f}, S {c['s_median']:.3f} (pure noise ~{c['noise_floor']:.3f})"
        )
        lines.append(
            "  S slice scaled: "
            + "; ".join(
                f"x{k}: effect {v['touch_effect']:.4f}, |dg| {v['g_abs_change']:.4f}" for k, v in r["scaled"].items()
            )
        )
    if "units" in r:
        u = r["units"]
        lines.append(
            f"  live units {u['alive']}/{u['units']}; share of the pre-activation touch change on dead "
            f"units {u['pre_activation_touch_change_on_dead_units']:.3f}"
        )
    if "keypoints" in r:
        k = r["keypoints"]
        lines.append(
            f"  spatial softmax on a {k['map_hw']} map: max attention median {k['max_attention_median']:.3f} "
            f"(p10 {k['max_attention_p10']:.3f}; uniform {k['uniform']:.3f})"
        )
    lines.append("  relative change |h - h_bare| / |h| per module:")
    for k, v in r["stages"].items():
        lines.append(f"    {k:60s} {v:.2e}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.bench.touch_pathway", description=__doc__.split("\n")[0])
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--dataset", default=None)
    p.add_argument("--grad-keys", type=int, default=8)
    p.add_argument("--scales", type=float, nargs="+", default=[1.0, 3.0, 10.0, 30.0])
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.grad_keys < 1:
        raise SystemExit(f"--grad-keys must be >= 1, got {a.grad_keys}")
    if any(not x > 0 for x in a.scales):
        raise SystemExit(f"--scales must all be > 0, got {a.scales}")
    res = []
    for d in a.run_dirs:
        r = pathway(d, a.dataset, a.grad_keys, scales=a.scales)
        print(format_report(r), flush=True)
        res.append(r)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
