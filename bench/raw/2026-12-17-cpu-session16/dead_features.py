"""How many of the visual encoder's output units (Linear + ReLU after the spatial softmax,
`ImageEncoder.out`) are alive in a trained policy: positive for at least one of the run's
training windows (every 8th window, both cameras, every observed frame). A unit that is dead
outputs 0 for every image, so the head receives no visual (and for RGB-S no touch) information
through it. (With feature_activation "none" there is no ReLU: "alive" then only counts units
that are positive somewhere, and the changes are of the Linear's output itself.) Also how much the encoder output changes when the RGB or the saliency is zeroed.

    PYTHONPATH=. python bench/raw/2026-12-17-cpu-session16/dead_features.py RUN_DIR...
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
        _, normalizer, dd = T.load_data(cfg, cfg.dataset_path, loaded.normalizer)
        policy = Policy(cfg.policy_config)
        ids = jnp.arange(0, dd.window_start.shape[0], 8)
        raw = gather_windows(dd, ids, normalizer)
        obs = T.batch_from_windows(raw, cfg, jax.random.PRNGKey(0), train=False)["obs"]

        def pre_relu(o):
            _, inter = policy.fusion.apply(loaded.variables["fusion"], o, train=False,
                                           capture_intermediates=lambda m, _: m.name == "out")
            leaves = [np.asarray(v) for p, v in jax.tree_util.tree_flatten_with_path(inter)[0]
                      if "visual_encoder" in jax.tree_util.keystr(p)]
            return leaves[0] if leaves else None

        z = pre_relu(obs)
        act = cfg.policy.fusion_config.get("feature_activation", "relu")
        out_of = (lambda a: np.maximum(a, 0)) if act == "relu" else (lambda a: a)
        rec = {"run": run, "fusion": cfg.policy.fusion, "seed": cfg.train.seed, "step": loaded.step,
               "feature_activation": act}
        if z is None:
            rec["note"] = "no visual encoder output layer found"
        else:
            alive = (z > 0).any(axis=0)
            rec.update({"units": int(z.shape[-1]), "alive_units": int(alive.sum()),
                        "positive_fraction": float((z > 0).mean())})
            for key in ("rgb", "saliency"):
                if key in obs:
                    o2 = dict(obs)
                    o2[key] = jnp.zeros_like(o2[key])
                    z2 = pre_relu(o2)
                    rec[f"encoder_change_without_{key}"] = float(
                        np.abs(out_of(z) - out_of(z2)).mean())
        print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
