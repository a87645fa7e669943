"""How a trained policy's networks run at inference: one settings type for evaluation, export and
the runtime.

`InferenceSettings` names the inference options a trained policy can be run with without
retraining: the diffusion sampler and its step count, the networks' computation dtype, how the
U-Net's weights are stored (int8 or the dtype's), how its convolutions are lowered and whether its
conditioning is hoisted out of the denoising loop. Each field is None where the policy's own
setting stands. It is made once, from a run's config and the user's overrides (`for_run`), and
applied to the run's `PolicyConfig` (`apply`) by the closed-loop evaluation
(`rgbs_jax.evaluate.Evaluator`), the artifact and ONNX exports (`rgbs_jax.export.export_policy`,
`rgbs_jax.onnx_export.export_onnx`); the runtime reads the settings an artifact was exported with
back from its manifest (`from_policy_config_dict`, `RuntimePolicy.inference`).

No imports beyond the standard library: the runtime (jax and numpy only) reads it too.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

SAMPLERS = ("ddpm", "ddim")
DTYPES = ("float32", "bfloat16")
WEIGHT_FORMATS = ("dtype", "int8")
CONV1D = ("xla", "patches")
DIFFUSION_ONLY = ("inference_weights", "conv1d", "hoist_conditioning")  # refused for other heads


def _choice(name: str, value, choices) -> None:
    if value is not None and value not in choices:
        raise ValueError(f"InferenceSettings.{name} must be None or one of {list(choices)}, got {name}={value!r}")


@dataclasses.dataclass(frozen=True)
class InferenceSettings:
    """Inference options of a trained policy (None: the policy's own).

    Attributes:
      sampler: the diffusion sampler, "ddpm" | "ddim" (diffusion heads only; other heads have
        none: ignored there, or refused by `apply(strict=True)`).
      num_inference_steps: the sampler's denoising steps (a positive int).
      dtype: the networks' computation dtype, "float32" | "bfloat16" (`PolicyConfig.with_dtype`).
      inference_weights: "dtype" | "int8": the diffusion U-Net's kernels in int8 with
        per-output-channel scales (`DiffusionConfig.inference_weights`).
      conv1d: "xla" | "patches": how the diffusion U-Net's convolutions are computed.
      hoist_conditioning: the U-Net's step MLP and FiLM projections computed once per chunk
        instead of every denoising step (`DiffusionConfig.hoist_conditioning`; the same actions).
    The last three apply to the diffusion head only (`apply` refuses them for others).
    """

    sampler: str | None = None
    num_inference_steps: int | None = None
    dtype: str | None = None
    inference_weights: str | None = None
    conv1d: str | None = None
    hoist_conditioning: bool | None = None

    def __post_init__(self):
        _choice("sampler", self.sampler, SAMPLERS)
        n = self.num_inference_steps
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            raise ValueError(
                f"InferenceSettings.num_inference_steps must be None or a positive int, got num_inference_steps={n!r}"
            )
        _choice("dtype", self.dtype, DTYPES)
        _choice("inference_weights", self.inference_weights, WEIGHT_FORMATS)
        _choice("conv1d", self.conv1d, CONV1D)
        if self.hoist_conditioning is not None and not isinstance(self.hoist_conditioning, bool):
            raise ValueError(
                f"InferenceSettings.hoist_conditioning must be None, True or False, got "
                f"hoist_conditioning={self.hoist_conditioning!r}"
            )

    @classmethod
    def for_run(cls, config, **overrides) -> InferenceSettings:
        """The settings a run (`TrainConfig`) is evaluated and exported with: `overrides` (the
        fields; None: not overridden) over, for a diffusion head, its eval.sampler and
        eval.num_inference_steps (None there too: the head's)."""
        fields = {k: v for k, v in overrides.items() if v is not None}
        unknown = sorted(set(fields) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise TypeError(
                f"InferenceSettings has no field {unknown[0]!r} (fields: {[f.name for f in dataclasses.fields(cls)]})"
            )
        if config.policy.head == "dp":
            fields.setdefault("sampler", config.eval.sampler)
            fields.setdefault("num_inference_steps", config.eval.num_inference_steps)
        return cls(**fields)

    def replace(self, **kw) -> InferenceSettings:
        return dataclasses.replace(self, **kw)

    def apply(self, policy_config, *, strict: bool = False):
        """`policy_config` (a `PolicyConfig`) with these settings: the sampler (`with_sampler`;
        for a head without one ignored, or with `strict` (the exporter, where a sampler is asked
        for explicitly) refused), the dtype (`with_dtype`), conv1d and hoist_conditioning, the
        weight format (`with_inference_weights`). ValueError naming the setting for a
        diffusion-only one on another head."""
        pc = policy_config.with_sampler(self.sampler, self.num_inference_steps, strict=strict)
        if self.dtype is not None:
            pc = pc.with_dtype(self.dtype)
        for name in ("conv1d", "hoist_conditioning"):
            value = getattr(self, name)
            if value is None:
                continue
            if pc.head != "dp":
                raise ValueError(f"{name}={value!r} applies to the diffusion head only; head={pc.head!r}")
            pc = pc.replace(head_config=dataclasses.replace(pc.head_config, **{name: value}))
        if self.inference_weights is not None:
            pc = pc.with_inference_weights(self.inference_weights)
        return pc

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_policy_config_dict(cls, d: Mapping[str, Any]) -> InferenceSettings:
        """The settings a `PolicyConfig.to_dict()` (e.g. an artifact manifest's "policy_config")
        runs with, every field given (a head without a sampler: sampler and steps None, the
        diffusion-only fields None)."""
        hc = d.get("head_config") or {}
        fusion = d.get("fusion") or {}
        dtypes = {fusion.get("dtype", "float32"), hc.get("dtype", "float32")}
        dtype = "bfloat16" if "bfloat16" in dtypes else "float32"  # as `PolicyConfig.dtype`
        if d.get("head") != "dp":
            return cls(dtype=dtype)
        steps = hc.get("num_inference_steps") or hc.get("num_train_timesteps")
        return cls(
            sampler=hc.get("sampler"),
            num_inference_steps=None if steps is None else int(steps),
            dtype=dtype,
            inference_weights=hc.get("inference_weights", "dtype"),
            conv1d=hc.get("conv1d", "xla"),
            hoist_conditioning=bool(hc.get("hoist_conditioning", False)),
        )


def inference_settings(inference: InferenceSettings | None = None, **fields) -> InferenceSettings:
    """`inference` (None: `InferenceSettings()`) with the fields given by name and not None
    replaced: what a function taking both an `inference` argument and the settings one by one
    (the exports' keywords) runs with. TypeError naming an unknown field."""
    names = [f.name for f in dataclasses.fields(InferenceSettings)]
    unknown = sorted(set(fields) - set(names))
    if unknown:
        raise TypeError(f"unknown inference setting {unknown[0]!r} (InferenceSettings fields: {names})")
    base = InferenceSettings() if inference is None else inference
    if not isinstance(base, InferenceSettings):
        raise TypeError(f"inference must be an InferenceSettings or None, got {type(base).__name__}")
    given = {k: v for k, v in fields.items() if v is not None}
    return dataclasses.replace(base, **given) if given else base
