"""The deployable policy as an ONNX model (jax2onnx), its sampler noise an input.

    python -m rgbs_jax.onnx_export --checkpoint RUN_OR_STEP_DIR --out policy.onnx
        [--sampler ddim --steps 10] [--variant constant|force] [--constant-sigma 8]

Needs the `onnx` extra (jax2onnx, onnx, onnxruntime) in an environment of its own: jax2onnx pins
orbax-checkpoint < 0.11.37, older than the main install's (docs/deploy.md). The model computes
`rgbs_jax.export.make_noise_inference_fn` (FK of the tactile nodes, saliency, centre crop,
normalization, encoder, fusion, the whole denoising chain, unnormalization) with the EMA weights
and normalizer as constants:

    inputs:  rgb uint8 (T_o, C, S, S, 3), joints (T_o, 22) rad, tactile (T_o, 44) N,
             K (C, 3, 3), R (C, 3, 3), t (C, 3)   (what the jax.export artifact's function takes)
             noise_init (1, horizon, 22) [, noise_steps (n, 1, horizon, 22) for DDPM / DDIM eta > 0]
    outputs: action (n_action_steps, 22) rad, saliency (T_o, C, s, s)

ONNX has no keyed random numbers (`RandomNormal` takes a seed attribute, not a threefry key), so
the noise is drawn on the host from the runtime's key (`rgbs_jax.runtime.onnx.OnnxPolicy`, with
the key -> noise function stored in the model's metadata as jax.export bytes): the same key gives
the jax.export artifact's actions (tests/runtime/test_runtime_onnx.py).

Conversion goes through the jaxpr, not through jax2onnx's tracing of the Python function: jax2onnx
0.17.1 replaces `jnp.matmul` while tracing, and its batching rule of that replacement fails on the
FK's vmapped (3, 3) @ (3,) products (`dot_general requires contracting dimensions to have the same
shape`). Its lowering of `lax.scan` to an ONNX `Loop` (the sampler's chain) gives a loop body that
onnxruntime refuses (`Slice ... Unexpected axis value`, the body's shapes unknown), so every scan
is unrolled (`unrolled_fn`): the graph holds num_inference_steps copies of the denoiser, all
reading the same weight initializers; and the saliency is rendered with the loop-free "reduce"
renderer (the same maps; the default "fold" has a `while` of traced trip count). Two more
jax2onnx 0.17.1 lowerings that onnxruntime 1.32 refuses are avoided: the ResNet stem's max pool
(`reduce_window_max` on NHWC becomes a MaxPool over all four axes, "Unsupported pooling size") is
evaluated as the maximum of its window's strided slices (`_max_pool_by_slices`, the same values),
and the eval centre crop is a static slice (`data.augment.augment_images`; as a vmapped
`dynamic_slice` it was a gather that became a GatherND of the wrong output shape, failing in the
Reshape after it).
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import dataclasses
import json
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np

from envs.robot import constants as rc
from rgbs_jax.inference import InferenceSettings, inference_settings
from rgbs_jax.runtime.onnx import METADATA_KEY, ONNX_FORMAT  # noqa: F401  (the reader's names)

OBS_INPUTS = ("rgb", "joints", "tactile", "K", "R", "t")
ONNX_SETTINGS = ("sampler", "num_inference_steps")  # the InferenceSettings the ONNX export offers
NOISE_INPUTS = ("init", "steps")


# -- jaxpr with its loops unrolled --------------------------------------------------------------
def _eval_unrolled(jaxpr, consts, *args):
    """`jax.core.eval_jaxpr` that runs every `scan` as a Python loop over its steps (and inlines
    the jit calls around them), so that the trace has no loop primitive left."""
    from jax.extend import core

    env = {}

    def read(v):
        return v.val if isinstance(v, core.Literal) else env[v]

    for v, x in zip(jaxpr.constvars, consts):
        env[v] = x
    for v, x in zip(jaxpr.invars, args):
        env[v] = x
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        if name == "scan":
            outs = _scan_unrolled(eqn.params, invals)
        elif name == "reduce_window_max":
            outs = [_max_pool_by_slices(invals[0], **eqn.params)]
        elif name in ("pjit", "jit", "closed_call", "core_call"):
            inner = eqn.params.get("jaxpr") or eqn.params.get("call_jaxpr")
            outs = _eval_unrolled(inner.jaxpr, inner.consts, *invals)
        else:
            with eqn.ctx.manager:
                outs = eqn.primitive.bind(*invals, **eqn.primitive.get_bind_params(eqn.params))
            if not eqn.primitive.multiple_results:
                outs = [outs]
        for v, x in zip(eqn.outvars, outs):
            env[v] = x
    return [read(v) for v in jaxpr.outvars]


def _scan_unrolled(params, invals):
    import jax.numpy as jnp

    body = params["jaxpr"]
    n_consts, n_carry, length = params["num_consts"], params["num_carry"], params["length"]
    consts, carry, xs = invals[:n_consts], invals[n_consts : n_consts + n_carry], invals[n_consts + n_carry :]
    ys = []
    steps = range(length - 1, -1, -1) if params["reverse"] else range(length)
    for i in steps:
        outs = _eval_unrolled(body.jaxpr, body.consts, *consts, *carry, *(x[i] for x in xs))
        carry, y = outs[:n_carry], outs[n_carry:]
        ys.append(y)
    if params["reverse"]:
        ys = ys[::-1]
    n_ys = len(body.jaxpr.outvars) - n_carry
    stacked = [jnp.stack([y[k] for y in ys]) for k in range(n_ys)]
    return [*carry, *stacked]


def _max_pool_by_slices(x, *, window_dimensions, window_strides, padding, base_dilation, window_dilation):
    """`lax.reduce_window_max` (the ResNet stem's 3x3 / 2 max pool on NHWC) as the maximum of its
    window's strided slices of the -inf-padded input: the same values. jax2onnx 0.17.1 lowers the
    primitive to an ONNX MaxPool whose kernel spans all four NHWC axes ((1, 3, 3, 1) on a
    (1, 1, N, H, W, C) view), which onnxruntime refuses (`MaxPool ... Unsupported pooling size`:
    it pools over 1 to 3 spatial axes); slices and Max convert as they are."""
    import itertools

    import jax.numpy as jnp

    if any(d != 1 for d in (*base_dilation, *window_dilation)):
        raise NotImplementedError(f"reduce_window_max with dilations {base_dilation} / {window_dilation}")
    x = jnp.pad(x, [(int(lo), int(hi)) for lo, hi in padding], constant_values=-jnp.inf)
    out = [(n - k) // s + 1 for n, k, s in zip(x.shape, window_dimensions, window_strides)]
    best = None
    for offset in itertools.product(*(range(k) for k in window_dimensions)):
        tap = x[tuple(slice(o, o + s * (n - 1) + 1, s) for o, s, n in zip(offset, window_strides, out))]
        best = tap if best is None else jnp.maximum(best, tap)
    return best


@contextlib.contextmanager
def _loop_free_saliency():
    """Saliency rendered with `renderer="reduce"` (one max-reduction over the nodes, the same maps
    as the default "fold") while tracing: "fold" skips inactive nodes with a `fori_loop` of traced
    trip count, a `while` that cannot be unrolled and that jax2onnx lowers to the same refused
    ONNX `Loop`."""
    from rgbs_jax.saliency import gaussian

    old = gaussian._DEFAULT_RENDERER  # noqa: SLF001
    gaussian._DEFAULT_RENDERER = "reduce"  # noqa: SLF001
    try:
        yield
    finally:
        gaussian._DEFAULT_RENDERER = old  # noqa: SLF001


def unrolled_fn(fn, *specs):
    """`fn` as a function of the same arguments whose trace has no `scan` (every loop unrolled),
    by evaluating its jaxpr (traced with standard JAX, saliency by `_loop_free_saliency`) step by
    step."""
    with _loop_free_saliency():
        closed = jax.make_jaxpr(fn)(*specs)
    out_tree = jax.tree_util.tree_structure(jax.eval_shape(fn, *specs))

    def run(*args):
        flat = jax.tree_util.tree_leaves(args)
        return jax.tree_util.tree_unflatten(out_tree, _eval_unrolled(closed.jaxpr, closed.consts, *flat))

    return run


# -- export -------------------------------------------------------------------------------------
def _jax2onnx():
    try:
        import jax2onnx  # noqa: F401  pylint: disable=import-outside-toplevel
        import onnx  # noqa: F401  pylint: disable=import-outside-toplevel
    except ImportError as e:
        raise ImportError(
            f"the ONNX export needs jax2onnx and onnx ({e}): install the 'onnx' extra in an "
            "environment of its own (jax2onnx pins orbax-checkpoint < 0.11.37; "
            "docs/deploy.md)"
        ) from None
    return jax2onnx


def export_onnx(
    policy_config,
    variables,
    normalizer,
    *,
    task: str,
    saliency_config,
    image_size: int,
    camera_names: Sequence[str],
    kinematic_chain,
    out_path,
    augment=None,
    variant: str = "constant",
    constant_sigma: float | None = None,
    joint_ranges=None,
    extra: Mapping[str, Any] | None = None,
    inference: InferenceSettings | None = None,
    **inference_fields,
) -> dict:
    """Converts the policy's noise-input inference step to an ONNX file; returns its manifest
    (also stored in the model's metadata under `METADATA_KEY`).

    Arguments as `rgbs_jax.export.export_policy`'s, for one saliency `variant` ("constant": equal
    sigmas of `constant_sigma`, default the training sigma_min; "force": the training rendering).
    Of the `InferenceSettings` only the sampler and its steps: the networks compute in float32
    with the float32 weights (the artifact's dtype / int8 / conv1d / hoisting options are refused
    with a ValueError naming them).
    """
    from rgbs_jax import export as ex
    from rgbs_jax.data.augment import AugmentConfig, crop_size
    from rgbs_jax.policy import Policy
    from rgbs_jax.saliency.config import SaliencyConfig

    jax2onnx = _jax2onnx()
    if isinstance(saliency_config, Mapping):
        saliency_config = SaliencyConfig(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in saliency_config.items()}
        )
    if augment is None:
        augment = AugmentConfig(kind="none")
    elif isinstance(augment, Mapping):
        augment = AugmentConfig(**augment)
    if variant not in ex.VARIANTS:
        raise ValueError(f"variant must be one of {ex.VARIANTS}, got variant={variant!r}")
    camera_names = ex._check_args(
        policy_config,
        task=task,
        image_size=image_size,  # noqa: SLF001
        camera_names=camera_names,
        augment=augment,
        platforms=("cpu",),
        variants=(variant,),
    )
    settings = inference_settings(inference, **inference_fields)
    others = {k: v for k, v in settings.to_dict().items() if v is not None and k not in ONNX_SETTINGS}
    if others:
        name, value = next(iter(others.items()))
        raise ValueError(
            f"the ONNX export runs the networks in float32 with the float32 weights: "
            f"{name}={value!r} is not offered (only {list(ONNX_SETTINGS)})"
        )
    policy_config = settings.apply(policy_config, strict=True)
    policy = Policy(policy_config)
    sal = ex.saliency_variants(saliency_config, constant_sigma)[variant]
    weights = ex.flatten_variables(variables)
    norm = ex.normalizer_arrays(normalizer)
    _, _, obs_spec, key_spec = ex.input_specs(
        policy_config, weights, norm, num_cameras=len(camera_names), image_size=image_size
    )
    noise_fn = ex.make_noise_fn(policy)
    noise_spec = jax.eval_shape(noise_fn, key_spec)
    noise_names = [k for k in NOISE_INPUTS if k in noise_spec]
    fn = ex.make_noise_inference_fn(
        policy, chain=kinematic_chain, saliency_config=sal, image_size=image_size, augment=augment
    )

    def flat(*args):  # positional ONNX inputs -> (action, saliency); weights and norm constants
        obs = dict(zip(OBS_INPUTS, args[: len(OBS_INPUTS)]))
        noise = dict(zip(noise_names, args[len(OBS_INPUTS) :]))
        out = fn(weights, norm, obs, noise)
        return out["action"], out["saliency"]

    specs = [obs_spec[k] for k in OBS_INPUTS] + [noise_spec[k] for k in noise_names]
    model = jax2onnx.to_onnx(
        unrolled_fn(flat, *specs),
        specs,
        model_name="rgbs_policy",
        input_names=[*OBS_INPUTS, *(f"noise_{k}" for k in noise_names)],
        output_names=["action", "saliency"],
    )
    noise_exported = jax.export.export(jax.jit(noise_fn), platforms=("cpu",))(key_spec)
    s = crop_size(augment, (image_size, image_size))[0]
    manifest = {
        "format": ONNX_FORMAT,
        "task": task,
        "head": policy_config.head,
        "fusion": policy_config.fusion.name,
        "policy_config": policy_config.to_dict(),
        "image_size": int(image_size),
        "policy_image_size": int(s),
        "camera_names": list(camera_names),
        "joint_names": list(rc.JOINT_NAMES),
        "joint_ranges": None if joint_ranges is None else np.asarray(joint_ranges, float).tolist(),
        "tactile_nodes": ex.tactile_nodes(kinematic_chain),
        "world_from_base": ex.world_from_base(kinematic_chain).tolist(),
        "saliency_variant": variant,
        "saliency": jsonable_saliency(sal),
        "obs_horizon": policy_config.obs_horizon,
        "n_action_steps": policy_config.n_action_steps,
        "sampler": ex.sampler_info(policy_config),
        "control_hz": ex.CONTROL_HZ,
        "inputs": {
            **ex._specs_json(obs_spec),  # noqa: SLF001
            **{f"noise_{k}": {"shape": list(noise_spec[k].shape), "dtype": "float32"} for k in noise_names},
        },
        "outputs": {
            "action": [policy_config.n_action_steps, rc.NUM_JOINTS],
            "saliency": [policy_config.obs_horizon, len(camera_names), s, s],
        },
        "noise_fn": base64.b64encode(bytes(noise_exported.serialize())).decode(),
        "jax_version": jax.__version__,
        **(dict(extra) if extra else {}),
    }
    entry = model.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(manifest, sort_keys=True)
    _write_atomic(out_path, model.SerializeToString())
    return manifest


def jsonable_saliency(cfg) -> dict:
    from rgbs_jax.serialize import jsonable

    return jsonable(dataclasses.asdict(cfg))


def _write_atomic(path, data: bytes) -> None:
    """`data` at `path`, a crash leaving the old file or the new one (the dataset writer's
    temp-file / fsync / rename / directory-fsync sequence)."""
    from pathlib import Path

    from rgbs_jax.data.storage import _write_file_atomic

    _write_file_atomic(Path(path), data)


def export_checkpoint(checkpoint, out_path, *, inference: InferenceSettings | None = None, **kw) -> dict:
    """Loads a checkpoint and converts it: `export_onnx` with
    `rgbs_jax.export.checkpoint_export_args` (what `python -m rgbs_jax.export` exports: the run's
    inference settings under `inference` and the settings named in `kw`)."""
    from rgbs_jax.export import checkpoint_export_args

    return export_onnx(out_path=out_path, **checkpoint_export_args(checkpoint, inference=inference, **kw))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.onnx_export", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="run directory or <run>/checkpoints/<step>")
    p.add_argument("--out", required=True, help="ONNX file to write (e.g. policy.onnx)")
    p.add_argument("--sampler", choices=("ddpm", "ddim"), default=None)
    p.add_argument("--steps", type=int, default=None, help="diffusion inference steps")
    p.add_argument(
        "--variant",
        choices=("constant", "force"),
        default="constant",
        help="saliency width: constant (the real robot's) or force (the training rendering)",
    )
    p.add_argument("--constant-sigma", type=float, default=None)
    a = p.parse_args(argv)
    inference = InferenceSettings(sampler=a.sampler, num_inference_steps=a.steps)
    m = export_checkpoint(a.checkpoint, a.out, inference=inference, variant=a.variant, constant_sigma=a.constant_sigma)
    print(
        f"wrote {a.out}: task {m['task']}, head {m['head']}, fusion {m['fusion']}, variant "
        f"{m['saliency_variant']}, sampler {m['sampler']}, inputs {list(m['inputs'])}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
