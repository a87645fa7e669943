"""Trained policy -> one self-contained deployment artifact (`rgbs_jax.runtime` loads it).

    python -m rgbs_jax.export --checkpoint RUN_OR_STEP_DIR --out policy.rgbs [--sampler ddim
        --steps 10] [--constant-sigma 8] [--platforms cpu,cuda] [--dtype bfloat16]
        [--conv1d patches] [--hoist-conditioning] [--int8-weights]

The artifact (format in `rgbs_jax.runtime.artifact`) holds the policy's whole inference step as a
`jax.export` function (StableHLO, lowered for CPU and CUDA), its EMA weights and normalization
statistics as inputs (params.npz, so the StableHLO stays small), and a JSON manifest. The function
takes the observation in model units, not normalized:

    weights: {"params/<path>": array}   EMA variables, flattened with "/"-joined keys
    norm:    {"<key>/scale", "<key>/offset"} for key in proprio, tactile, action (min-max, [-1, 1])
    obs:     {"rgb":     uint8   (T_o, C, S, S, 3)   images at the rendering size S (the dataset's
                                                      image size), RGB
              "joints":  float32 (T_o, 22)           joint angles (rad), JOINT_NAMES order (sim
                                                      convention: the hand flat at 0)
              "tactile": float32 (T_o, 44)           tactile readings (N), TACTILE_NODE_NAMES order
              "K": (C, 3, 3), "R": (C, 3, 3), "t": (C, 3)   cameras of the S x S image, world frame}
    key:     uint32 (2,)                              threefry2x32 key data for sampling
    -> {"action":   float32 (n_action_steps, 22)      joint targets (rad), JOINT_NAMES order
        "saliency": float32 (T_o, C, s, s)            the maps the policy saw (s = policy size)}

Inside, in the order training and evaluation use: FK of the 44 tactile nodes from the joints
(`kinematics.tactile_node_positions`, Eq. 2), `saliency_from_contacts` at S x S (one renderer for
sim, training and runtime), the evaluation-mode augmentation (centre crop S -> s), normalization,
`Policy.predict_action_chunk`, unnormalization. Two variants are exported: "force" (the training
SaliencyConfig) and "constant" (sigma_min = sigma_max, the real robot's constant width; App. A.2).

ONNX (LeRobot issues #3146, #3493): `rgbs_jax.onnx_export` converts `make_noise_inference_fn`,
this step with the sampler's noise an input instead of a key (an ONNX graph has no keyed random
numbers: jax2onnx lowers threefry draws to `RandomUniform`, which ignores the key), and the runtime
draws the noise on the host from its key (`make_noise_fn`), so the ONNX actions for a key are this
function's (tests/runtime/test_runtime_onnx.py). jax2onnx pins orbax-checkpoint < 0.11.37, so it is
the `onnx` extra, installed in an environment of its own (docs/deploy.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from rgbs_jax.inference import InferenceSettings, inference_settings
from rgbs_jax.runtime import artifact as art
from rgbs_jax.serialize import jsonable

PLATFORMS = ("cpu", "cuda")
VARIANTS = ("force", "constant")
NORM_KEYS = ("proprio", "tactile", "action")
CONTROL_HZ = rc.CONTROL_HZ


# -- weights ------------------------------------------------------------------------------------
def flatten_variables(variables: Mapping[str, Any], prefix: str = "params") -> dict[str, np.ndarray]:
    """Nested dict of arrays -> {"params/a/b": np.ndarray}; refuses keys containing '/'."""
    out = {}

    def rec(d, path):
        if isinstance(d, Mapping):
            for k, v in d.items():
                if not isinstance(k, str) or "/" in k or not k:
                    raise ValueError(f"variables key {k!r} at {path!r} must be a non-empty str without '/'")
                rec(v, f"{path}/{k}")
        else:
            out[path] = np.asarray(d)

    rec(variables, prefix)
    return out


def unflatten_weights(flat: Mapping[str, Any], prefix: str = "params") -> dict:
    """Inverse of `flatten_variables` (works on traced arrays)."""
    root: dict = {}
    for key, value in flat.items():
        parts = key.split("/")
        if parts[0] != prefix:
            continue
        d = root
        for p in parts[1:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = value
    return root


def normalizer_arrays(normalizer) -> dict[str, np.ndarray]:
    """{"norm/<key>/scale", "norm/<key>/offset"} (float32) from a `Normalizer`."""
    out = {}
    for key in NORM_KEYS:
        if key not in normalizer.stats:
            raise ValueError(
                f"normalizer lacks key {key!r} (has {list(normalizer.stats)}); the "
                f"exported policy normalizes {list(NORM_KEYS)}"
            )
        for f in ("scale", "offset"):
            out[f"norm/{key}/{f}"] = np.asarray(normalizer.stats[key][f], np.float32)
    return out


# -- the inference function ---------------------------------------------------------------------
def _policy_inputs(obs, norm, *, chain, saliency_config, image_size: int, augment, fusion):
    """Model-unit steps (rgb (T, C, S, S, 3) uint8, joints (T, 22), tactile (T, 44), K, R, t) ->
    the policy's observation at batch 1 (`policy_obs`, evaluation mode: FK of the tactile nodes,
    saliency, centre crop S -> s, normalization), as training and evaluation build it."""
    from rgbs_jax.observation import node_saliency, policy_obs
    from rgbs_jax.saliency.camera import CameraParams

    cams = CameraParams(obs["K"], obs["R"], obs["t"])
    q = obs["joints"].astype(jnp.float32)  # (T, 22) rad
    tactile = obs["tactile"].astype(jnp.float32)  # (T, 44) N
    sal = node_saliency(chain, q, tactile, cams, saliency_config, image_size)  # (T, C, S, S)
    rgb = obs["rgb"].astype(jnp.float32) / 255.0  # (T, C, S, S, 3)
    return policy_obs(
        rgb[None],
        sal[None],
        (q * norm["norm/proprio/scale"] + norm["norm/proprio/offset"])[None],
        (tactile * norm["norm/tactile/scale"] + norm["norm/tactile/offset"])[None],
        augment=augment,
        fusion=fusion,
        rng=jax.random.PRNGKey(0),
        train=False,
    )


def _to_joint_targets(act, norm):
    """Normalized actions -> joint targets (rad)."""
    return (act - norm["norm/action/offset"]) / norm["norm/action/scale"]


def make_inference_fn(policy, *, chain, saliency_config, image_size: int, augment):
    """The pure inference step `fn(weights, norm, obs, key) -> {"action", "saliency"}` (module
    docstring). Static: the policy, the kinematic chain, the SaliencyConfig, sizes, augmentation."""
    fusion = None if policy.config.fusion is None else policy.config.fusion.name

    def fn(weights, norm, obs, key):
        pobs = _policy_inputs(
            obs,
            norm,
            chain=chain,
            saliency_config=saliency_config,
            image_size=image_size,
            augment=augment,
            fusion=fusion,
        )
        rng = jax.random.wrap_key_data(key, impl="threefry2x32")
        act = policy.predict_action_chunk(unflatten_weights(weights), pobs, rng)[0]  # (n, 22) normalized
        return {
            "action": _to_joint_targets(act, norm),
            "saliency": pobs["saliency"][0],
        }  # (T_o, C, s, s): what the policy saw

    return fn


def make_noise_inference_fn(policy, *, chain, saliency_config, image_size: int, augment):
    """The inference step with the sampler's noise an input instead of a key:
    `fn(weights, norm, obs, noise) -> {"action", "saliency"}`, noise `Policy.sampler_noise`'s dict
    at batch 1 ({"init": (1, horizon, 22)} and, for DDPM or DDIM with eta > 0, {"steps":
    (n, 1, horizon, 22)}; {} for a deterministic head). With `make_noise_fn`'s noise of a key,
    `make_inference_fn`'s actions for that key. What the ONNX export converts (`rgbs_jax.onnx_export`):
    an ONNX graph has no keyed random numbers."""
    fusion = None if policy.config.fusion is None else policy.config.fusion.name

    def fn(weights, norm, obs, noise):
        pobs = _policy_inputs(
            obs,
            norm,
            chain=chain,
            saliency_config=saliency_config,
            image_size=image_size,
            augment=augment,
            fusion=fusion,
        )
        act = policy.predict_action_chunk(unflatten_weights(weights), pobs, None, noise=noise)[0]
        return {"action": _to_joint_targets(act, norm), "saliency": pobs["saliency"][0]}

    return fn


def make_noise_fn(policy):
    """`noise_fn(key) -> noise`: uint32 (2,) threefry key data -> the noise `make_inference_fn`
    draws from that key at batch 1 (`Policy.sampler_noise`), the input of
    `make_noise_inference_fn`."""

    def fn(key):
        return policy.sampler_noise(jax.random.wrap_key_data(key, impl="threefry2x32"), 1)

    return fn


def make_step_fn(policy, *, chain, saliency_config, image_size: int, augment):
    """Streaming, part 1: `step_fn(weights, norm, obs) -> {"g", "proprio", "saliency"}`, one
    observation step's condition token (D_g,), normalized proprio (P,) and saliency map
    (C, s, s). `obs` is one step of the inference function's input: rgb (C, S, S, 3) uint8,
    joints (22,), tactile (44,), K, R, t. `weights` need only the fusion's ("params/fusion/...",
    `part_weights`). For policies with `per_step_conditioning` only."""
    if not policy.per_step_conditioning:
        raise ValueError(
            f"fusion {policy.config.fusion.name!r} conditions on a window of steps, "
            "so its steps cannot be encoded one at a time (streaming)"
        )
    fusion = policy.config.fusion.name

    def fn(weights, norm, obs):
        one = {k: obs[k][None] if k in ("rgb", "joints", "tactile") else obs[k] for k in obs}  # T = 1
        pobs = _policy_inputs(
            one,
            norm,
            chain=chain,
            saliency_config=saliency_config,
            image_size=image_size,
            augment=augment,
            fusion=fusion,
        )
        g = policy.encode(unflatten_weights(weights), pobs, train=False)  # (1, 1, D_g)
        return {"g": g[0, 0], "proprio": pobs["proprio"][0, 0], "saliency": pobs["saliency"][0, 0]}

    return fn


def make_act_fn(policy):
    """Streaming, part 2: `act_fn(weights, norm, cond, key) -> {"action"}` from the T_o steps'
    {"g": (T_o, D_g), "proprio": (T_o, P)} of `make_step_fn` (oldest first): the inference
    function's actions for the same observations and key, without re-encoding past steps.
    `weights` need only the head's ("params/head/...", `part_weights`)."""

    def fn(weights, norm, cond, key):
        rng = jax.random.wrap_key_data(key, impl="threefry2x32")
        full = policy.sample_from_condition(unflatten_weights(weights), cond["g"][None], cond["proprio"][None], rng)
        s = policy.config.action_start
        return {"action": _to_joint_targets(full[0, s : s + policy.config.n_action_steps], norm)}

    return fn


def part_weights(weights: Mapping[str, Any], part: str) -> dict:
    """The flattened weights of one part of the policy, "fusion" or "head" (what the streaming
    step and act functions take: each call then passes only the buffers it reads)."""
    if part not in ("fusion", "head"):
        raise ValueError(f"part must be 'fusion' or 'head', got {part!r}")
    return {k: v for k, v in weights.items() if k.startswith(f"params/{part}/")}


def input_specs(policy_config, weights, norm, *, num_cameras: int, image_size: int):
    """jax.ShapeDtypeStruct pytrees of (weights, norm, obs, key)."""
    T, C, S = policy_config.obs_horizon, num_cameras, image_size
    f32 = jnp.float32
    sds = jax.ShapeDtypeStruct
    obs = {
        "rgb": sds((T, C, S, S, 3), jnp.uint8),
        "joints": sds((T, rc.NUM_JOINTS), f32),
        "tactile": sds((T, rc.NUM_TACTILE_NODES), f32),
        "K": sds((C, 3, 3), f32),
        "R": sds((C, 3, 3), f32),
        "t": sds((C, 3), f32),
    }
    w = {k: sds(v.shape, v.dtype) for k, v in weights.items()}
    n = {k: sds(v.shape, v.dtype) for k, v in norm.items()}
    return w, n, obs, sds((2,), jnp.uint32)


def _specs_json(specs) -> dict:
    """{name: ShapeDtypeStruct} -> {name: {"shape", "dtype"}} for the manifest."""
    return {k: {"shape": list(x.shape), "dtype": str(x.dtype)} for k, x in specs.items()}


def streaming_specs(policy_config, obs_spec):
    """jax.ShapeDtypeStruct pytrees of the step function's obs (one step of `obs_spec`) and the
    act function's cond."""
    from rgbs_jax.models.fusion import cond_dim

    sds = jax.ShapeDtypeStruct
    step_obs = {
        k: sds(x.shape[1:] if k in ("rgb", "joints", "tactile") else x.shape, x.dtype) for k, x in obs_spec.items()
    }
    T = policy_config.obs_horizon
    cond = {"g": sds((T, cond_dim(policy_config.fusion)), jnp.float32), "proprio": sds((T, rc.NUM_JOINTS), jnp.float32)}
    return step_obs, cond


def sampler_info(policy_config) -> dict:
    hc = policy_config.head_config
    if not hasattr(hc, "sampler"):
        return {"name": "deterministic", "num_inference_steps": 0}
    n = hc.num_inference_steps or hc.num_train_timesteps
    return {"name": hc.sampler, "num_inference_steps": int(n), "num_train_timesteps": int(hc.num_train_timesteps)}


def tactile_nodes(chain) -> list[dict]:
    """[{"name", "link", "offset": [x, y, z] (m)}] of the 44 nodes, in TACTILE_NODE_NAMES order."""
    out = []
    for name in rc.TACTILE_NODE_NAMES:
        i = chain.site_index(name)
        out.append(
            {
                "name": name,
                "link": chain.body_names[int(chain.site_body[i])],
                "offset": np.asarray(chain.site_pos[i], np.float64).tolist(),
            }
        )
    return out


def world_from_base(chain) -> np.ndarray:
    """(4, 4) pose of the robot's base link (chain body 1, welded) in the model's world frame."""
    from rgbs_jax import kinematics

    xpos, xmat = kinematics.forward_kinematics(chain, jnp.zeros(rc.NUM_JOINTS))
    T = np.eye(4)
    T[:3, :3] = np.asarray(xmat[1], np.float64)
    T[:3, 3] = np.asarray(xpos[1], np.float64)
    return T


def saliency_variants(saliency_config, constant_sigma: float | None = None) -> dict:
    """{"force": the training SaliencyConfig, "constant": sigma_min = sigma_max = constant_sigma
    (default the training sigma_min), the real robot's constant width}."""
    sigma_c = saliency_config.sigma_min if constant_sigma is None else constant_sigma
    if (
        isinstance(sigma_c, bool)
        or not isinstance(sigma_c, (int, float))
        or not (math.isfinite(sigma_c) and sigma_c > 0)
    ):
        raise ValueError(f"constant_sigma must be a finite number > 0, got {constant_sigma!r}")
    return {
        "force": saliency_config,
        "constant": dataclasses.replace(saliency_config, sigma_min=float(sigma_c), sigma_max=float(sigma_c)),
    }


def _check_args(policy_config, *, task, image_size, camera_names, augment, platforms, variants):
    from envs.tasks import TASKS
    from rgbs_jax.data.augment import crop_size

    if task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}, got task={task!r}")
    fus = policy_config.fusion
    if fus is None:
        raise ValueError("policy_config.fusion is None: only registry fusions can be exported")
    names = tuple(camera_names)
    if len(names) != fus.num_cameras or len(set(names)) != len(names):
        raise ValueError(
            f"camera_names must be {fus.num_cameras} distinct names (fusion "
            f"num_cameras), got camera_names={list(names)}"
        )
    if fus.proprio_dim != rc.NUM_JOINTS or fus.tactile_dim != rc.NUM_TACTILE_NODES:
        raise ValueError(
            f"the runtime feeds proprio {rc.NUM_JOINTS} and tactile "
            f"{rc.NUM_TACTILE_NODES}; fusion has proprio_dim={fus.proprio_dim}, "
            f"tactile_dim={fus.tactile_dim}"
        )
    if policy_config.action_dim != rc.NUM_JOINTS:
        raise ValueError(
            f"actions must be the {rc.NUM_JOINTS} joint targets, got action_dim={policy_config.action_dim}"
        )
    if isinstance(image_size, bool) or not isinstance(image_size, int) or image_size < 1:
        raise ValueError(f"image_size must be a positive int, got image_size={image_size!r}")
    seen = crop_size(augment, (image_size, image_size))
    if tuple(seen) != tuple(fus.image_size):
        raise ValueError(
            f"image_size={image_size} with augmentation {augment} gives policy images "
            f"{tuple(seen)}, but the fusion expects {tuple(fus.image_size)}"
        )
    bad = [p for p in platforms if p not in PLATFORMS]
    if bad or not platforms:
        raise ValueError(f"platforms must be a non-empty subset of {PLATFORMS}, got {list(platforms)}")
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants:
        raise ValueError(f"variants must be a non-empty subset of {VARIANTS}, got {list(variants)}")
    return names


def export_policy(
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
    constant_sigma: float | None = None,
    platforms: Sequence[str] = PLATFORMS,
    variants: Sequence[str] = VARIANTS,
    joint_ranges=None,
    extra: Mapping[str, Any] | None = None,
    streaming: bool | None = None,
    inference: InferenceSettings | None = None,
    **inference_fields,
) -> dict:
    """Exports a policy to one artifact file (written atomically) and returns its manifest.

    Args:
      policy_config: the `PolicyConfig`; variables: its (EMA) variables {"fusion", "head"}.
      normalizer: the training `Normalizer` (keys proprio, tactile, action).
      task: task name (recorded). saliency_config: the training `SaliencyConfig` (or its dict).
      image_size: side S (px) of the rendered/stored images (the dataset's `data.image_size`);
        `augment` (an `AugmentConfig` or dict; default none) maps it to the policy's input size.
      camera_names: the C cameras, in the policy's camera order.
      kinematic_chain: `kinematics.KinematicChain` of the robot (the world frame of the cameras).
      out_path: artifact file to write.
      constant_sigma: width (px at 224, scaled like the training sigmas) of the "constant" variant;
        default the training sigma_min.
      platforms: lowering platforms of the exported functions.
      variants: which saliency variants to export ("force", "constant").
      joint_ranges: optional (22, 2) joint limits (rad, JOINT_NAMES order, e.g.
        `rgbs_jax.sim.model.joint_ranges(mj_model)`); the runtime refuses readings outside them.
      extra: JSON-able additions to the manifest (e.g. the checkpoint's step).
      inference: the `InferenceSettings` the artifact's functions run with (None fields, or
        None: the policy's own), applied strictly (`InferenceSettings.apply(strict=True)`: a
        sampler for a head without one is refused, like the diffusion-only settings):
        sampler / num_inference_steps: the diffusion sampler ("ddpm" | "ddim") and its steps.
        dtype: "float32" | "bfloat16", the networks' computation dtype in the artifact. With
        bfloat16 the function takes the U-Net's layer weights in bfloat16
        (`Policy.inference_variables`); params.npz keeps the float32 weights and the runtime casts
        them once when it loads the file.
        conv1d: "xla" | "patches", how the diffusion U-Net's convolutions are computed ("patches"
        is the faster one at batch 1 on a GPU, bench/RESULTS.md).
        hoist_conditioning: compute the diffusion U-Net's step MLP and FiLM projections once per
        chunk instead of every denoising step (`DiffusionConfig.hoist_conditioning`).
        inference_weights: "dtype" | "int8", how the diffusion U-Net's weights are stored
        (`DiffusionConfig.inference_weights`). With "int8" the artifact's params.npz holds what
        the function takes: the U-Net's kernels in int8 with their per-output-channel scales (a
        quarter of float32's bytes); the float32 weights stay in the checkpoint.
      inference_fields: the settings by name (sampler=, dtype=, ...; None: not given), over
        `inference` (`rgbs_jax.inference.inference_settings`).
      streaming: also export the policy in two parts, a per-step encoder (`make_step_fn`, one
        per variant) and the sampler from the T_o steps' tokens (`make_act_fn`), so that the
        runtime encodes each observation once, when it arrives, and a prediction encodes only
        the newest step (`RuntimePolicy(streaming=...)`). Default: whenever the fusion allows it
        (`Policy.per_step_conditioning`: every fusion but clip); True for clip is refused.
    """
    from rgbs_jax.data.augment import AugmentConfig, crop_size
    from rgbs_jax.policy import Policy
    from rgbs_jax.saliency.config import SaliencyConfig

    if isinstance(saliency_config, Mapping):
        saliency_config = SaliencyConfig(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in saliency_config.items()}
        )
    if not isinstance(saliency_config, SaliencyConfig):
        raise TypeError(f"saliency_config must be a SaliencyConfig or dict, got {type(saliency_config).__name__}")
    if augment is None:
        augment = AugmentConfig(kind="none")
    elif isinstance(augment, Mapping):
        augment = AugmentConfig(**augment)
    platforms, variants = tuple(platforms), tuple(variants)
    camera_names = _check_args(
        policy_config,
        task=task,
        image_size=image_size,
        camera_names=camera_names,
        augment=augment,
        platforms=platforms,
        variants=variants,
    )
    if joint_ranges is not None:
        joint_ranges = np.asarray(joint_ranges, np.float64)
        if (
            joint_ranges.shape != (rc.NUM_JOINTS, 2)
            or not np.all(np.isfinite(joint_ranges))
            or np.any(joint_ranges[:, 0] >= joint_ranges[:, 1])
        ):
            raise ValueError(
                f"joint_ranges must be finite (22, 2) [lo, hi] rows with lo < hi, got {joint_ranges.tolist()}"
            )
        joint_ranges = joint_ranges.tolist()
    policy_config = inference_settings(inference, **inference_fields).apply(policy_config, strict=True)
    policy = Policy(policy_config)
    if streaming is None:
        streaming = policy.per_step_conditioning
    elif not isinstance(streaming, bool):
        raise ValueError(f"streaming must be True, False or None, got streaming={streaming!r}")
    elif streaming and not policy.per_step_conditioning:
        raise ValueError(
            f"streaming=True: fusion {policy_config.fusion.name!r} conditions on a window of "
            "steps (its tactile encoder reads past steps), so it cannot be encoded step by step"
        )
    stored = flatten_variables(variables)  # params.npz: the float32 weights as trained
    infer_vars = policy.inference_variables(variables)
    weights = stored if infer_vars is variables else flatten_variables(infer_vars)  # what the function takes
    if getattr(policy_config.head_config, "inference_weights", "dtype") == "int8":
        # int8 kernels and their scales are not a cast of float32: store them (floats as float32,
        # cast to the function's dtypes at load like the other exports)
        stored = {k: (v.astype(np.float32) if jnp.issubdtype(v.dtype, jnp.floating) else v) for k, v in weights.items()}
    norm = normalizer_arrays(normalizer)
    sal_cfgs = saliency_variants(saliency_config, constant_sigma)
    specs = input_specs(policy_config, weights, norm, num_cameras=len(camera_names), image_size=image_size)
    # the runtime casts params.npz's float32 to the function's input dtypes once, at load
    members = {art.PARAMS: art.npz_bytes({**stored, **norm})}
    for v in variants:
        fn = make_inference_fn(
            policy, chain=kinematic_chain, saliency_config=sal_cfgs[v], image_size=image_size, augment=augment
        )
        exp = jax.export.export(jax.jit(fn), platforms=platforms)(*specs)
        members[art.function_member(v)] = bytes(exp.serialize())
    stream_info = None
    if streaming:
        step_obs, cond = streaming_specs(policy_config, specs[2])
        for v in variants:
            fn = make_step_fn(
                policy, chain=kinematic_chain, saliency_config=sal_cfgs[v], image_size=image_size, augment=augment
            )
            exp = jax.export.export(jax.jit(fn), platforms=platforms)(
                part_weights(specs[0], "fusion"), specs[1], step_obs
            )
            members[art.step_member(v)] = bytes(exp.serialize())
        exp = jax.export.export(jax.jit(make_act_fn(policy)), platforms=platforms)(
            part_weights(specs[0], "head"), specs[1], cond, specs[3]
        )
        members[art.ACT_MEMBER] = bytes(exp.serialize())
        stream_info = {"step_obs": _specs_json(step_obs), "cond": _specs_json(cond)}
    s = crop_size(augment, (image_size, image_size))[0]
    fus = policy_config.fusion
    manifest = {
        "format": art.ARTIFACT_FORMAT,
        "schema_version": art.SCHEMA_VERSION,
        "task": task,
        "head": policy_config.head,
        "fusion": fus.name,
        "policy_config": policy_config.to_dict(),
        "image_size": int(image_size),
        "policy_image_size": int(s),
        "augment": dataclasses.asdict(augment),
        "camera_names": list(camera_names),
        "joint_names": list(rc.JOINT_NAMES),
        "joint_ranges": joint_ranges,
        "tactile_nodes": tactile_nodes(kinematic_chain),
        "kinematic_chain": kinematic_chain.to_dict(),
        "world_from_base": world_from_base(kinematic_chain).tolist(),
        "saliency": {v: jsonable(dataclasses.asdict(sal_cfgs[v])) for v in VARIANTS},
        "variants": list(variants),
        "obs_horizon": policy_config.obs_horizon,
        "action_horizon": policy_config.action_horizon,
        "n_action_steps": policy_config.n_action_steps,
        "action_start": policy_config.action_start,
        "sampler": sampler_info(policy_config),
        "control_hz": CONTROL_HZ,
        "normalizer": normalizer.to_dict(),
        "platforms": list(platforms),
        "jax_version": jax.__version__,
        "inputs": {
            "weights": sorted(weights),
            "norm": sorted(norm),
            "obs": _specs_json(specs[2]),
            "key": {"shape": [2], "dtype": "uint32", "impl": "threefry2x32"},
        },
        "outputs": {
            "action": [policy_config.n_action_steps, rc.NUM_JOINTS],
            "saliency": [policy_config.obs_horizon, len(camera_names), s, s],
        },
        "streaming": stream_info,
        **(dict(extra) if extra else {}),
    }
    return art.write_artifact(out_path, manifest, members)


# -- command line -------------------------------------------------------------------------------
def checkpoint_export_args(checkpoint, *, inference: InferenceSettings | None = None, **kw) -> dict:
    """The keyword arguments of `export_policy` but `out_path` for a checkpoint (a run directory
    or <run>/checkpoints/<step>, loaded with `rgbs_jax.checkpoint.load_policy`): its EMA policy,
    normalizer, task, saliency, image size, cameras, the task's kinematic chain and joint ranges,
    and the run's inference settings (`InferenceSettings.for_run`: a diffusion head samples as the
    run is evaluated) under `inference` and the settings named in `kw`; then the rest of `kw`.
    `rgbs_jax.onnx_export.export_checkpoint` uses the same."""
    from envs.tasks import get_task
    from rgbs_jax.checkpoint import load_policy  # training stack, only needed here
    from rgbs_jax.kinematics import KinematicChain
    from rgbs_jax.sim.model import joint_ranges, load_model

    lp = load_policy(checkpoint)
    cfg = lp.config
    names = [f.name for f in dataclasses.fields(InferenceSettings)]
    named = inference_settings(inference, **{k: kw.pop(k) for k in names if k in kw})
    kw["inference"] = InferenceSettings.for_run(cfg, **named.to_dict())
    mj_model = load_model(get_task(cfg.task))
    return dict(
        policy_config=lp.policy_config,
        variables=lp.variables,
        normalizer=lp.normalizer,
        task=cfg.task,
        saliency_config=cfg.saliency,
        image_size=cfg.data.image_size,
        camera_names=rc.CAMERA_NAMES[: lp.policy_config.fusion.num_cameras],
        kinematic_chain=KinematicChain.from_mujoco(mj_model),
        augment=cfg.data.augment_config(),
        joint_ranges=joint_ranges(mj_model),
        extra={"checkpoint": {"path": lp.path, "step": lp.step, "run_name": cfg.name}},
        **kw,
    )


def export_checkpoint(checkpoint, out_path, *, inference: InferenceSettings | None = None, **kw) -> dict:
    """Loads a checkpoint with `rgbs_jax.checkpoint.load_policy` and exports it (`export_policy`
    with `checkpoint_export_args`)."""
    return export_policy(out_path=out_path, **checkpoint_export_args(checkpoint, inference=inference, **kw))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.export", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="run directory or <run>/checkpoints/<step>")
    p.add_argument("--out", required=True, help="artifact file to write (e.g. policy.rgbs)")
    p.add_argument(
        "--sampler",
        choices=("ddpm", "ddim"),
        default=None,
        help="diffusion sampler (default: the run's eval.sampler, else the head's)",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="diffusion inference steps (default: eval.num_inference_steps, else the head's)",
    )
    p.add_argument(
        "--constant-sigma",
        type=float,
        default=None,
        help="width of the constant-width variant (px at 224; default sigma_min)",
    )
    p.add_argument("--platforms", default=",".join(PLATFORMS), help="comma-separated")
    p.add_argument(
        "--dtype",
        choices=("float32", "bfloat16"),
        default=None,
        help="computation dtype of the networks in the artifact (default: the run's)",
    )
    p.add_argument(
        "--conv1d",
        choices=("xla", "patches"),
        default=None,
        help="how the diffusion U-Net's convolutions are computed (default: the run's)",
    )
    p.add_argument(
        "--hoist-conditioning",
        action="store_true",
        default=None,
        help="compute the U-Net's step MLP and FiLM projections once per chunk (same actions)",
    )
    p.add_argument(
        "--int8-weights",
        dest="inference_weights",
        action="store_const",
        const="int8",
        default=None,
        help="store the diffusion U-Net's kernels in int8 with per-output-channel "
        "scales (a quarter of float32's bytes per denoising step)",
    )
    p.add_argument(
        "--no-streaming",
        dest="streaming",
        action="store_false",
        default=None,
        help="leave out the per-step encoder and sampler (the runtime's streaming mode; "
        "exported by default for every fusion but clip)",
    )
    a = p.parse_args(argv)
    inference = InferenceSettings(
        sampler=a.sampler,
        num_inference_steps=a.steps,
        dtype=a.dtype,
        conv1d=a.conv1d,
        hoist_conditioning=a.hoist_conditioning,
        inference_weights=a.inference_weights,
    )
    m = export_checkpoint(
        a.checkpoint,
        a.out,
        inference=inference,
        constant_sigma=a.constant_sigma,
        streaming=a.streaming,
        platforms=tuple(s for s in a.platforms.split(",") if s),
    )
    print(
        f"wrote {a.out}: task {m['task']}, head {m['head']}, fusion {m['fusion']}, "
        f"variants {m['variants']}, platforms {m['platforms']}, streaming "
        f"{'yes' if m['streaming'] else 'no'}, checksum {m['checksum'][:12]}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
