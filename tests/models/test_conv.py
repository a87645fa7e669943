"""models.conv: the im2col path equals XLA's convolution (values and gradients), and the modules
keep flax's parameters."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.models import conv as C

CASES = [  # (input shape, kernel, strides, padding): the shapes of our ResNet / U-Net on small inputs
    ((3, 2, 2, 8), (3, 3), (1, 1), ((1, 1), (1, 1))),  # ResNet layer4 at 64 px: 2 x 2 under 3 x 3
    ((3, 2, 3, 8), (3, 3), (2, 2), ((1, 1), (1, 1))),  # strided, odd size
    ((3, 1, 1, 8), (3, 3), (1, 1), ((1, 1), (1, 1))),
    ((4, 4, 16), (5,), (1,), ((2, 2),)),  # U-Net level T = 4, kernel 5
    ((4, 2, 16), (3,), (2,), ((1, 1),)),  # its downsampling conv
    ((4, 3, 16), (5,), (1,), ((1, 3),)),  # asymmetric padding
]


@pytest.mark.parametrize("shape,kernel,strides,padding", CASES)
def test_patches_match_xla_convolution(shape, kernel, strides, padding):
    assert C.use_patches(shape, kernel)  # these are the cases the CPU path takes
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=shape), jnp.float32)
    w = jnp.asarray(rng.normal(size=kernel + (shape[-1], 6)), jnp.float32)
    dims = C._FLAX_DIMS[len(kernel)]
    dn = jax.lax.conv_dimension_numbers(x.shape, w.shape, dims)

    def ref(x, w):
        return jax.lax.conv_general_dilated(
            x, w, strides, padding, dimension_numbers=dn, precision=jax.lax.Precision.HIGHEST
        )

    def ours(x, w):
        return C.conv_general_dilated(x, w, strides, padding, dimension_numbers=dn, precision=jax.lax.Precision.HIGHEST)

    np.testing.assert_allclose(ours(x, w), ref(x, w), rtol=1e-5, atol=1e-5)
    loss = lambda f: lambda x, w: jnp.sum(jnp.sin(f(x, w)))  # noqa: E731
    for a, b in zip(jax.grad(loss(ours), (0, 1))(x, w), jax.grad(loss(ref), (0, 1))(x, w)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


def test_large_inputs_stay_on_xla():
    assert not C.use_patches((2, 16, 16, 8), (3, 3))
    assert not C.use_patches((2, 8, 16), (5,))


def test_conv_module_keeps_flax_names_and_values():
    x = jnp.asarray(np.random.default_rng(1).normal(size=(2, 2, 2, 4)), jnp.float32)
    ours, ref = C.Conv(5, (3, 3), padding=1), nn.Conv(5, (3, 3), padding=1)
    p = ref.init(jax.random.PRNGKey(0), x)
    assert jax.tree.map(jnp.shape, ours.init(jax.random.PRNGKey(0), x)) == jax.tree.map(jnp.shape, p)
    np.testing.assert_allclose(ours.apply(p, x), ref.apply(p, x), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("T", [4, 8])
def test_conv_transpose_matches_flax(T):
    """The U-Net's upsampling: torch ConvTranspose1d(d, d, 4, stride 2, padding 1)."""
    x = jnp.asarray(np.random.default_rng(2).normal(size=(3, T, 8)), jnp.float32)
    kw = dict(features=6, kernel_size=(4,), strides=(2,), padding=((2, 2),))
    ours, ref = C.ConvTranspose(**kw), nn.ConvTranspose(**kw)
    p = ref.init(jax.random.PRNGKey(0), x)
    q = ours.init(jax.random.PRNGKey(0), x)
    assert jax.tree.map(jnp.shape, q) == jax.tree.map(jnp.shape, p)
    np.testing.assert_allclose(ours.apply(p, x), ref.apply(p, x), rtol=1e-5, atol=1e-5)
    assert ours.apply(p, x).shape == (3, 2 * T, 6)
    g_ours = jax.grad(lambda p: jnp.sum(jnp.sin(ours.apply(p, x))))(p)
    g_ref = jax.grad(lambda p: jnp.sum(jnp.sin(ref.apply(p, x))))(p)
    for a, b in zip(jax.tree.leaves(g_ours), jax.tree.leaves(g_ref)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
