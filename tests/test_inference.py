"""`InferenceSettings`, the one inference-settings type of evaluation, export and the runtime:
validation naming the field, a run's settings (`for_run`), applying them to a PolicyConfig as the
exporter and the evaluator did one option at a time, and reading them back from a manifest's
policy config."""

import dataclasses

import pytest

from rgbs_jax.config import load_config
from rgbs_jax.inference import InferenceSettings, inference_settings
from rgbs_jax.policy import PolicyConfig, tiny_config


def test_bad_settings_are_refused_naming_the_field():
    for kw, match in (
        (dict(sampler="euler"), "InferenceSettings.sampler.*'euler'"),
        (dict(num_inference_steps=0), "num_inference_steps=0"),
        (dict(num_inference_steps=True), "num_inference_steps=True"),
        (dict(dtype="float16"), "InferenceSettings.dtype.*'float16'"),
        (dict(inference_weights="int4"), "inference_weights='int4'"),
        (dict(conv1d="fft"), "conv1d='fft'"),
        (dict(hoist_conditioning=1), "hoist_conditioning=1"),
    ):
        with pytest.raises(ValueError, match=match):
            InferenceSettings(**kw)
    with pytest.raises(TypeError, match="unknown inference setting 'precision'"):
        inference_settings(precision="int8")
    with pytest.raises(TypeError, match="no field 'unroll'"):
        InferenceSettings.for_run(load_config("cpu", None, []), unroll=2)


def test_for_run_takes_the_eval_sampler_of_a_diffusion_run_only():
    dp = load_config("cpu", None, ["policy.head=dp", "eval.sampler=ddim", "eval.num_inference_steps=7"])
    assert InferenceSettings.for_run(dp) == InferenceSettings(sampler="ddim", num_inference_steps=7)
    assert InferenceSettings.for_run(dp, sampler="ddpm", dtype="bfloat16", conv1d=None) == InferenceSettings(
        sampler="ddpm", num_inference_steps=7, dtype="bfloat16"
    )
    act = load_config("cpu", None, ["policy.head=act", "eval.sampler=ddim"])
    assert InferenceSettings.for_run(act) == InferenceSettings()
    base = InferenceSettings(sampler="ddim")
    assert inference_settings(base, dtype="bfloat16", sampler=None) == InferenceSettings(
        sampler="ddim", dtype="bfloat16"
    )
    assert inference_settings(None) == InferenceSettings() and inference_settings(base) is base


def test_apply_is_the_options_applied_one_by_one():
    pc = tiny_config("dp", "rgbs")
    s = InferenceSettings(
        sampler="ddim",
        num_inference_steps=3,
        dtype="bfloat16",
        inference_weights="int8",
        conv1d="patches",
        hoist_conditioning=True,
    )
    by_hand = pc.with_sampler("ddim", 3, strict=True).with_dtype("bfloat16")
    by_hand = by_hand.replace(
        head_config=dataclasses.replace(by_hand.head_config, conv1d="patches", hoist_conditioning=True)
    )
    by_hand = by_hand.with_inference_weights("int8")
    assert s.apply(pc, strict=True) == by_hand
    assert InferenceSettings().apply(pc) == pc
    # read back from the manifest's policy config: every field given
    back = InferenceSettings.from_policy_config_dict(by_hand.to_dict())
    assert back == s
    plain = InferenceSettings.from_policy_config_dict(PolicyConfig.from_dict(pc.to_dict()).to_dict())
    hc = pc.head_config
    assert plain == InferenceSettings(
        sampler=hc.sampler,
        num_inference_steps=hc.num_inference_steps or hc.num_train_timesteps,
        dtype="float32",
        inference_weights="dtype",
        conv1d="xla",
        hoist_conditioning=False,
    )


def test_heads_without_a_sampler():
    act = tiny_config("act", "rgbs")
    assert InferenceSettings(sampler="ddim").apply(act) == act  # evaluation: ignored
    with pytest.raises(ValueError, match="apply to the diffusion head only"):
        InferenceSettings(sampler="ddim").apply(act, strict=True)  # export: refused
    for kw in (dict(conv1d="patches"), dict(hoist_conditioning=True), dict(inference_weights="int8")):
        with pytest.raises(ValueError, match=f"{next(iter(kw))}=.*diffusion head only"):
            InferenceSettings(**kw).apply(act)
    assert InferenceSettings(dtype="bfloat16").apply(act).dtype == "bfloat16"
    assert InferenceSettings.from_policy_config_dict(act.with_dtype("bfloat16").to_dict()) == InferenceSettings(
        dtype="bfloat16"
    )
