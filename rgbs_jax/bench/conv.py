"""`python -m rgbs_jax.bench.conv`: the CPU convolution path of `rgbs_jax.models.conv` against
XLA's own convolution, measured in the same run.

Rows: the convolutions of the CPU preset whose maps are smaller than their window (the ResNet's
last stage, the U-Net's deepest level), its transposed convolution, then the whole diffusion U-Net
of the CPU preset (down_dims (64, 128, 256), horizon 16, batch 16) forward and forward + backward.
Baseline: the same modules with `models.conv.ENABLED = False` (every convolution through
`lax.conv_general_dilated` / `lax.conv_transpose`'s lowering). Prints the median ms per call and the ratio.
On a GPU both columns take the XLA path (the CPU path is CPU-only), so the ratio is ~1 there.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax.bench.saliency import time_fn
from rgbs_jax.models import conv as C


def _measure(make, x, *extra, iters: int) -> tuple[float, float]:
    """(fwd ms, fwd+bwd ms), medians, of a freshly traced module under the current C.ENABLED."""
    module = make()
    params = module.init(jax.random.PRNGKey(0), x, *extra)
    fwd = jax.jit(lambda p, x: module.apply(p, x, *extra))
    grad = jax.jit(jax.grad(lambda p, x: jnp.sum(module.apply(p, x, *extra) ** 2), argnums=(0, 1)))
    return 1e3 * time_fn(fwd, params, x, repeats=iters), 1e3 * time_fn(grad, params, x, repeats=iters)


def rows(iters: int = 20) -> list[dict]:
    from rgbs_jax.models.unet1d import ConditionalUnet1D

    rng = np.random.default_rng(0)
    arr = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)  # noqa: E731
    B = 16
    cases = [
        ("ResNet layer4 conv 3x3, 64 maps of 2x2x128", lambda: C.Conv(128, (3, 3), padding=1), (arr(64, 2, 2, 128),)),
        ("U-Net conv k5, T=4, 256 ch (batch 16)", lambda: C.Conv(256, (5,), padding=((2, 2),)), (arr(B, 4, 256),)),
        (
            "U-Net upsampling, T=4 -> 8, 128 ch",
            lambda: C.ConvTranspose(128, (4,), strides=(2,), padding=((2, 2),)),
            (arr(B, 4, 128),),
        ),
        (
            "U-Net (64, 128, 256), horizon 16, batch 16",
            lambda: ConditionalUnet1D(22, (64, 128, 256), step_embed_dim=32),
            (arr(B, 16, 22), jnp.zeros((B,), jnp.int32), arr(B, 420)),
        ),
    ]
    out = []
    for name, make, args in cases:
        res = {}
        for enabled in (False, True):
            C.ENABLED = enabled
            try:
                res[enabled] = _measure(make, *args, iters=iters)
            finally:
                C.ENABLED = True
        (bf, bb), (of, ob) = res[False], res[True]
        out.append(
            {
                "case": name,
                "xla_fwd_ms": bf,
                "ours_fwd_ms": of,
                "fwd_ratio": bf / of,
                "xla_fwdbwd_ms": bb,
                "ours_fwdbwd_ms": ob,
                "fwdbwd_ratio": bb / ob,
            }
        )
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.bench.conv", description=__doc__.split("\n\n")[0])
    p.add_argument("--iters", type=int, default=20)
    a = p.parse_args(argv)
    print(f"backend {jax.default_backend()}, {jax.devices()[0].device_kind}")
    print("| case | XLA fwd ms | ours fwd ms | ratio | XLA fwd+bwd ms | ours fwd+bwd ms | ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in rows(a.iters):
        print(
            f"| {r['case']} | {r['xla_fwd_ms']:.2f} | {r['ours_fwd_ms']:.2f} | {r['fwd_ratio']:.1f}x | "
            f"{r['xla_fwdbwd_ms']:.2f} | {r['ours_fwdbwd_ms']:.2f} | {r['fwdbwd_ratio']:.1f}x |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
