"""Shared by the fusion test files: the tiny config and random observations."""

import jax

from rgbs_jax.models.fusion import example_obs

KEY = jax.random.PRNGKey(0)
# Tiny but non-degenerate: 64 px -> 2x2 trunk map; base width 16 (ResNet-18 is 64).
TINY = dict(num_cameras=2, image_size=(64, 64), resnet_width=16, feature_dim=16, num_keypoints=8)


def random_obs(cfg, b=2, t=1, seed=0):
    """Observations of `cfg`'s keys: images/saliency uniform in [0, 1], vectors in [-1, 1]."""
    k = jax.random.PRNGKey(seed)
    out = {}
    for i, (name, z) in enumerate(example_obs(cfg, b, t).items()):
        u = jax.random.uniform(jax.random.fold_in(k, i), z.shape)
        out[name] = u if name in ("rgb", "saliency") else 2 * u - 1
    return out


def jit_apply(model, train=False):
    return jax.jit(lambda v, o, r: model.apply(v, o, train=train, rngs={"dropout": r}))
