"""Convolutions that stay fast on the CPU when the image is smaller than the kernel.

XLA's CPU backend runs a convolution whose input is smaller than its window along some spatial
axis (the 2 x 2 maps of a ResNet-18's last stage under a 3 x 3 kernel, the T = 4 level of the
diffusion U-Net under a kernel of 5) on a slow generic path: measured on the 2-core development
machine, a 3 x 3 conv of 128 channels over 64 maps of 2 x 2 took 10.5 ms where the same FLOPs
at 4 x 4 x 64 took 0.9 ms, and a kernel-5 conv of 256 channels at T = 4 (batch 16) 9.2 ms against
0.3 ms at T = 8 x 128. `conv_general_dilated` computes those cases as patches x kernel, one
matrix product (im2col), and leaves every other case (and every other backend) to
`lax.conv_general_dilated`. Same parameters, same results up to float rounding.

`Conv` is `flax.linen.Conv` with this function: same module name ("Conv_0", ...), same
parameters ("kernel" (*window, C_in, C_out), "bias"), so checkpoints and the torchvision
converter are unaffected. `Conv`, `Dense` and `ConvTranspose` also take an int8 kernel with its
per-output-channel scale (`precision.quantize_layer_weights`, int8 inference of the U-Net).
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import lax

from rgbs_jax.models.precision import QUANT_SCALE

# Read when a function is traced: `rgbs_jax.bench.conv` turns it off for its baseline.
ENABLED = True


def _trivial(dilation) -> bool:
    return dilation is None or all(int(d) == 1 for d in dilation)


def _channels_last(dimension_numbers, ndim: int) -> bool:
    """flax's layout: lhs (N, *spatial, C), rhs (*window, C_in, C_out), out like lhs."""
    if dimension_numbers is None:
        return False
    dn = lax.conv_dimension_numbers((1,) * ndim, (1,) * ndim, dimension_numbers)
    n = ndim - 2
    last = (0, ndim - 1) + tuple(range(1, n + 1))
    return (
        tuple(dn.lhs_spec) == last
        and tuple(dn.out_spec) == last
        and tuple(dn.rhs_spec) == (ndim - 1, ndim - 2) + tuple(range(n))
    )


def use_patches(lhs_shape: Sequence[int], window: Sequence[int]) -> bool:
    """True where XLA's CPU convolution is slow: some spatial input axis shorter than the window."""
    return any(s < k for s, k in zip(lhs_shape[1:-1], window))


def conv_patches(lhs, rhs, window_strides, padding, precision=None, preferred_element_type=None):
    """Channels-last convolution as one matrix product (undilated, ungrouped).

    lhs (N, *S, C), rhs (*K, C, O), padding ((lo, hi), ...) per spatial axis -> (N, *S', O) with
    S'_i = (S_i + lo_i + hi_i - K_i) // stride_i + 1.
    """
    window = rhs.shape[:-2]
    x = jnp.pad(lhs, ((0, 0),) + tuple((int(lo), int(hi)) for lo, hi in padding) + ((0, 0),))
    out = [(x.shape[1 + i] - k) // s + 1 for i, (k, s) in enumerate(zip(window, window_strides))]
    taps = []
    for offset in itertools.product(*(range(k) for k in window)):
        idx = tuple(slice(o, o + s * (n - 1) + 1, s) for o, s, n in zip(offset, window_strides, out))
        taps.append(x[(slice(None),) + idx])  # (N, *S', C)
    patches = jnp.stack(taps, axis=-2).reshape(*x.shape[:1], *out, -1)  # (N, *S', prod(K) * C)
    kernel = rhs.reshape(-1, rhs.shape[-1])  # rows in the same (offset, channel) order
    return lax.dot_general(
        patches,
        kernel,
        (((patches.ndim - 1,), (0,)), ((), ())),
        precision=precision,
        preferred_element_type=preferred_element_type,
    )


def dilate(x, factors: Sequence[int]):
    """(N, *S, C) with factor - 1 zeros between neighbours along each spatial axis."""
    shape = (x.shape[0],) + tuple((n - 1) * f + 1 for n, f in zip(x.shape[1:-1], factors)) + (x.shape[-1],)
    idx = (slice(None),) + tuple(slice(None, None, int(f)) for f in factors)
    return jnp.zeros(shape, x.dtype).at[idx].set(x)


def conv_general_dilated(
    lhs,
    rhs,
    window_strides,
    padding,
    lhs_dilation=None,
    rhs_dilation=None,
    dimension_numbers=None,
    feature_group_count=1,
    batch_group_count=1,
    precision=None,
    preferred_element_type=None,
    *,
    always_patches=False,
):
    """`lax.conv_general_dilated`, computed by `conv_patches` where that is faster (module
    docstring): on the CPU, an input smaller than the window, or a dilated input (a transposed
    convolution, whose gradient XLA's CPU backend computes many times slower than this); with
    `always_patches`, on every backend (`ConvPatches`)."""
    plain = (
        not isinstance(padding, str)
        and feature_group_count == 1
        and batch_group_count == 1
        and _trivial(rhs_dilation)
        and _channels_last(dimension_numbers, lhs.ndim)
        and ENABLED
        and (jax.default_backend() == "cpu" or always_patches)
    )
    if plain and always_patches and _trivial(lhs_dilation):
        return conv_patches(lhs, rhs, window_strides, padding, precision, preferred_element_type)
    if plain and not _trivial(lhs_dilation):
        return conv_patches(dilate(lhs, lhs_dilation), rhs, window_strides, padding, precision, preferred_element_type)
    if plain and use_patches(lhs.shape, rhs.shape[:-2]):
        return conv_patches(lhs, rhs, window_strides, padding, precision, preferred_element_type)
    return lax.conv_general_dilated(
        lhs,
        rhs,
        window_strides,
        padding,
        lhs_dilation,
        rhs_dilation,
        dimension_numbers,
        feature_group_count,
        batch_group_count,
        precision=precision,
        preferred_element_type=preferred_element_type,
    )


def apply_quant_scale(module: nn.Module, y):
    """y times the layer's per-output-channel scale where its kernel is stored in int8
    (`precision.quantize_layer_weights`: the kernel's integers in the computation dtype, the bias
    divided by the scale); y unchanged for float weights (no scale among the layer's params)."""
    if module.has_variable("params", QUANT_SCALE):
        y = y * module.get_variable("params", QUANT_SCALE).astype(y.dtype)
    return y


class Conv(nn.Conv):
    """`flax.linen.Conv` (same name, parameters and result) that also reads int8 kernels."""

    def __call__(self, inputs):
        return apply_quant_scale(self, super().__call__(inputs))


class Dense(nn.Dense):
    """`flax.linen.Dense` (same name, parameters and result) that also reads int8 kernels."""

    def __call__(self, inputs):
        return apply_quant_scale(self, super().__call__(inputs))


_ConvLayer = Conv
Conv = functools.partial(_ConvLayer, conv_general_dilated=conv_general_dilated)
# The same layer computed as patches x kernel on every backend: one matrix product per convolution.
# The diffusion U-Net's 1-D convolutions at batch 1 (T <= 24, up to 2048 channels) run faster so on
# a GPU in bfloat16 than through cuDNN (`DiffusionConfig.conv1d`; measured in
# docs/findings.md#presets-and-constants-why-they-are-what-they-are).
ConvPatches = functools.partial(
    _ConvLayer, conv_general_dilated=functools.partial(conv_general_dilated, always_patches=True)
)


class ConvTranspose(nn.Module):
    """`flax.linen.ConvTranspose` with explicit padding and `transpose_kernel=False` (the same
    parameters, "kernel" (*window, C_in, C_out) and "bias", and the same result: a convolution of
    the input dilated by `strides`), computed through `conv_general_dilated`."""

    features: int
    kernel_size: Sequence[int]
    strides: Sequence[int]
    padding: Sequence[tuple[int, int]]
    use_bias: bool = True
    kernel_init: Any = nn.initializers.lecun_normal()
    bias_init: Any = nn.initializers.zeros_init()
    dtype: Any = None  # computation dtype (None: promote input and kernel, as flax)
    always_patches: bool = False  # as `ConvPatches`: patches x kernel on every backend

    @nn.compact
    def __call__(self, x):
        n = len(self.kernel_size)
        kernel = self.param("kernel", self.kernel_init, (*self.kernel_size, x.shape[-1], self.features))
        bias = self.param("bias", self.bias_init, (self.features,)) if self.use_bias else None
        x, kernel, bias = nn.dtypes.promote_dtype(x, kernel, bias, dtype=self.dtype)
        dn = lax.conv_dimension_numbers(x.shape, kernel.shape, _FLAX_DIMS[n])
        y = conv_general_dilated(
            x,
            kernel,
            (1,) * n,
            tuple(tuple(p) for p in self.padding),
            lhs_dilation=tuple(self.strides),
            dimension_numbers=dn,
            always_patches=self.always_patches,
        )
        if bias is not None:
            y = y + bias
        return apply_quant_scale(self, y)


_FLAX_DIMS = {1: ("NWC", "WIO", "NWC"), 2: ("NHWC", "HWIO", "NHWC"), 3: ("NDHWC", "DHWIO", "NDHWC")}
