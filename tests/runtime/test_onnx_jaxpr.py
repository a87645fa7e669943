"""`rgbs_jax.onnx_export.unrolled_fn`, the jaxpr rewrite that the ONNX conversion traces (runs
without jax2onnx): the same values as the function, with no `scan` and no `reduce_window_max`
left (jax2onnx 0.17.1 lowers those to ONNX a Loop / a MaxPool that onnxruntime refuses)."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax.onnx_export import unrolled_fn


def _primitives(fn, *args) -> set[str]:
    from jax.extend.core import jaxprs_in_params

    names = set()

    def walk(j):
        for e in j.eqns:
            names.add(e.primitive.name)
            for sub in jaxprs_in_params(e.params):
                walk(sub)

    walk(jax.make_jaxpr(fn)(*args).jaxpr)
    return names


def test_unrolled_fn_max_pool_and_scan_give_the_same_values():
    x = jnp.asarray(np.random.default_rng(0).normal(size=(3, 33, 30, 5)).astype(np.float32))

    def fn(h):  # the ResNet stem's pool (torchvision MaxPool2d(3, 2, 1)), an odd-sized one, a scan
        a = nn.max_pool(h, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))
        b = nn.max_pool(h, (2, 3), strides=(1, 2), padding="VALID")
        c, ys = jax.lax.scan(lambda c, r: (0.5 * c + jnp.tanh(r), c.sum()), h[0, 0], h[0, 1:5])
        return a, b, c, ys

    spec = jax.ShapeDtypeStruct(x.shape, x.dtype)
    run = unrolled_fn(fn, spec)
    assert {"reduce_window_max", "scan"} <= _primitives(fn, x)
    assert not {"reduce_window_max", "scan"} & _primitives(run, x)
    want, got = fn(x), run(x)
    for w, g in zip(want, got):
        assert w.shape == g.shape
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))  # max and the same adds: exact
    # the -inf padding: a window hanging over the border never takes a padded value
    neg = -jnp.abs(x) - 1.0
    np.testing.assert_array_equal(np.asarray(run(neg)[0]), np.asarray(fn(neg)[0]))
