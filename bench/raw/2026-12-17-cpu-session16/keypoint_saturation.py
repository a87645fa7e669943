"""Why does a policy's touch effect read exactly 0? For each run: the encoder features (the
spatial-softmax keypoints) of the open-loop contact windows with and without touch, and how
peaked each keypoint's softmax is (the largest attention weight over the H x W positions; 1.0 =
a hard argmax, whose position a small change of S cannot move, and whose gradient is 0).

    PYTHONPATH=. python bench/raw/2026-12-17-cpu-session16/keypoint_saturation.py RUN_DIR...
"""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import train as T
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.policy import Policy


def main(run_dirs):
    for run in run_dirs:
        loaded = ckpt.load_policy(run)
        cfg = loaded.config
        ds, normalizer, dd = T.load_data(cfg, cfg.dataset_path, loaded.normalizer)
        policy = Policy(cfg.policy_config)
        nw = dd.window_start.shape[0]
        ids = jnp.arange(0, nw, max(1, nw // 256))
        raw = gather_windows(dd, ids, normalizer)
        contact = np.asarray(jnp.any(raw["obs"]["contact_mask"].reshape(ids.shape[0], -1), axis=1))
        rng = jax.random.PRNGKey(0)
        batch = T.batch_from_windows(raw, cfg, rng, train=False)
        bare = T.batch_from_windows(T.remove_touch(raw, normalizer), cfg, rng, train=False)
        out = {}
        for name, b in (("touch", batch), ("bare", bare)):
            g, inter = policy.fusion.apply(loaded.variables["fusion"], b["obs"], train=False,
                                           capture_intermediates=lambda m, _: m.name == "keypoint_conv")
            logits = [np.asarray(v[0]) for v in jax.tree_util.tree_leaves(
                inter, is_leaf=lambda x: isinstance(x, tuple))]
            out[name] = (np.asarray(g), logits)
        g1, g0 = out["touch"][0][contact], out["bare"][0][contact]
        lg = out["touch"][1][0]  # (N*T*cams, H, W, K) keypoint logits
        flat = lg.reshape(lg.shape[0], -1, lg.shape[-1]) / cfg.policy.fusion_config["temperature"]
        p = jax.nn.softmax(jnp.asarray(flat), axis=1)
        pmax = np.asarray(jnp.max(p, axis=1))  # (N', K)
        spread = np.asarray(jnp.max(flat, axis=1) - jnp.median(flat, axis=1))
        rec = {"run": run, "contact_windows": int(contact.sum()),
               "feature_diff_mean": float(np.abs(g1 - g0).mean()),
               "feature_diff_max": float(np.abs(g1 - g0).max()),
               "windows_with_any_feature_change": int((np.abs(g1 - g0).max(axis=1) > 0).sum()),
               "softmax_max_weight_median": float(np.median(pmax)),
               "softmax_max_weight_p10": float(np.percentile(pmax, 10)),
               "keypoints_with_max_weight_over_0.99": float((pmax > 0.99).mean()),
               "logit_max_minus_median_median": float(np.median(spread))}
        print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
