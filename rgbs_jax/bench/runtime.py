"""Latency of the deployed policy vs the same inference step run in-process (not a test).

    python -m rgbs_jax.bench.runtime [--size tiny|paper] [--steps 10] [--iters 20]
                                     [--dtype bfloat16] [--conv1d patches] [--int8-weights] [--json F]

Exports a policy with random weights, loads it with `RuntimePolicy` and times, per prediction:

* baseline: `export.make_inference_fn` (FK + saliency + policy + normalization) under `jax.jit`,
  in the training process (no serialization);
* exported: `RuntimePolicy.infer`, the deserialized StableHLO with the same inputs;
* act: `RuntimePolicy.act`, adding the host-side conversions (native images cropped and resized,
  joint conventions) and the observation history;
* act, streaming: the same prediction in streaming mode (`RuntimePolicy(streaming=True)`), as
  `step` meets it: the T_o - 1 older steps were encoded when they arrived, so the prediction
  encodes only the newest step and samples (the latency from the last observation to the chunk);
* encode one step: `RuntimePolicy.encode_step`, what `step` spends on an arriving observation
  in the next prediction's window (off the prediction's critical path).

Prints each median (ms) and the ratios exported / baseline, act / baseline and act streaming /
act, measured in the same run. Runs on CPU or GPU (whatever jax's default backend is). Uses the training stack (flax, MuJoCo)
for the baseline; the runtime itself does not.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax.bench import median_ms as _median_ms
from rgbs_jax.inference import InferenceSettings


def run(
    size: str = "tiny",
    steps: int = 10,
    iters: int = 20,
    native=(640, 480),
    dtype: str = "float32",
    conv1d: str = "xla",
    inference_weights: str = "dtype",
) -> dict:
    from envs.robot import constants as rc
    from envs.tasks import get_task
    from rgbs_jax import export
    from rgbs_jax.data.augment import AugmentConfig
    from rgbs_jax.data.normalizer import fit_normalizer
    from rgbs_jax.kinematics import KinematicChain
    from rgbs_jax.policy import Policy, paper_config, tiny_config
    from rgbs_jax.runtime.policy import RuntimePolicy
    from rgbs_jax.saliency.config import SaliencyConfig
    from rgbs_jax.sim.model import load_model

    pc = tiny_config("dp", "rgbs") if size == "tiny" else paper_config("dp", "rgbs", norm="group")
    pc = pc.with_sampler("ddim", steps, strict=True)
    S = pc.fusion.image_size[0]
    # the baseline runs the policy exactly as the artifact does (one InferenceSettings for both)
    inference = InferenceSettings(dtype=dtype, conv1d=conv1d, inference_weights=inference_weights)
    policy = Policy(inference.apply(pc, strict=True))
    T, C = pc.obs_horizon, pc.fusion.num_cameras
    example = {
        "rgb": jnp.zeros((1, T, C, S, S, 3)),
        "saliency": jnp.zeros((1, T, C, S, S)),
        "proprio": jnp.zeros((1, T, 22)),
        "tactile": jnp.zeros((1, T, 44)),
    }
    shapes = jax.eval_shape(policy.init, jax.random.PRNGKey(0), example)
    leaves = [
        0.05 * jax.random.normal(jax.random.PRNGKey(i), x.shape, x.dtype)
        for i, x in enumerate(jax.tree_util.tree_leaves(shapes))
    ]
    variables = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(shapes), leaves)
    rs = np.random.default_rng(0)
    nz = fit_normalizer(
        {k: rs.normal(0, 1, (20, d)).astype(np.float32) for k, d in (("proprio", 22), ("action", 22), ("tactile", 44))}
    )
    chain = KinematicChain.from_mujoco(load_model(get_task("pick_place")))
    sal = SaliencyConfig()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.rgbs")
        export.export_policy(
            pc,
            variables,
            nz,
            task="pick_place",
            saliency_config=sal,
            image_size=S,
            camera_names=rc.CAMERA_NAMES[:C],
            kinematic_chain=chain,
            out_path=path,
            variants=("force",),
            inference=inference,
            platforms=({"gpu": "cuda"}.get(jax.default_backend(), jax.default_backend()),),
        )
        w, h = native
        Tcb = np.eye(4)
        Tcb[:3, 3] = [0.0, 0.0, 1.0]
        cam = {
            "intrinsics": {
                "width": w,
                "height": h,
                "ppx": (w - 1) / 2,
                "ppy": (h - 1) / 2,
                "fx": 0.9 * w,
                "fy": 0.9 * w,
                "model": "inverse_brown_conrady",
                "coeffs": [0] * 5,
            },
            "Tc_c2b": Tcb.tolist(),
        }
        calib = {"cameras": {n: cam for n in rc.CAMERA_NAMES[:C]}}
        rt = RuntimePolicy(path, calib, saliency_width="force", streaming=False)
        rt_s = RuntimePolicy(path, calib, saliency_width="force", streaming=True)
    rgb = rs.integers(0, 256, (T, C, S, S, 3), dtype=np.uint8)
    q = np.tile(np.r_[rc.ARM_HOME, np.zeros(16)], (T, 1)).astype(np.float32)
    tac = rs.uniform(0, 2, (T, 44)).astype(np.float32)
    key = np.asarray(jax.random.PRNGKey(0))
    fn = jax.jit(
        export.make_inference_fn(
            policy, chain=chain, saliency_config=sal, image_size=S, augment=AugmentConfig(kind="none")
        )
    )
    weights = jax.device_put(export.flatten_variables(policy.inference_variables(variables)))
    norm = jax.device_put(export.normalizer_arrays(nz))
    obs = {"rgb": rgb, "joints": q, "tactile": tac, **rt._cams}
    base = _median_ms(lambda: fn(weights, norm, obs, key), iters)
    exported = _median_ms(lambda: rt.infer(rgb, q, tac, key)["action"], iters)
    robot_obs = {
        "images": {n: rs.integers(0, 256, (h, w, 3), dtype=np.uint8) for n in rc.CAMERA_NAMES[:C]},
        "arm": np.rad2deg(rc.ARM_HOME),
        "hand": np.full(16, math.pi),
        "tactile": tac[0],
    }
    act = _median_ms(lambda: rt.act(robot_obs).q, iters)

    def act_streaming():  # the older T_o - 1 steps encoded on arrival, as `step` does
        for s in rt_s.history.steps[1:]:
            rt_s._encoded(s)
        return rt_s.act(robot_obs).q

    rt_s.act(robot_obs)  # fills the history
    act_s = _median_ms(act_streaming, iters)
    enc = _median_ms(lambda: rt_s.encode_step(rgb[0], q[0], tac[0])["g"], iters)
    res = {
        "backend": jax.default_backend(),
        "size": size,
        "ddim_steps": steps,
        "dtype": dtype,
        "conv1d": conv1d,
        "inference_weights": inference_weights,
        "obs_horizon": T,
        "baseline_ms": base,
        "exported_ms": exported,
        "act_ms": act,
        "act_streaming_ms": act_s,
        "encode_step_ms": enc,
        "exported_over_baseline": exported / base,
        "act_over_baseline": act / base,
        "act_streaming_over_act": act_s / act,
    }
    return res


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.bench.runtime", description=__doc__.split("\n")[0])
    p.add_argument("--size", choices=("tiny", "paper"), default="tiny")
    p.add_argument("--steps", type=int, default=10, help="DDIM steps")
    p.add_argument("--iters", type=int, default=20)
    p.add_argument(
        "--dtype",
        choices=("float32", "bfloat16"),
        default="float32",
        help="the artifact's computation dtype (export --dtype)",
    )
    p.add_argument(
        "--conv1d",
        choices=("xla", "patches"),
        default="xla",
        help="the U-Net's convolutions in the artifact (export --conv1d)",
    )
    p.add_argument(
        "--int8-weights",
        dest="inference_weights",
        action="store_const",
        const="int8",
        default="dtype",
        help="the U-Net's kernels in int8 in the artifact (export --int8-weights)",
    )
    p.add_argument("--json", default=None, help="also write the results to this JSON file")
    a = p.parse_args(argv)
    r = run(a.size, a.steps, a.iters, dtype=a.dtype, conv1d=a.conv1d, inference_weights=a.inference_weights)
    if a.json:
        import json

        with open(a.json, "w") as f:
            json.dump(r, f, indent=1)
    print(
        f"backend {r['backend']}, {r['size']} DP rgbs ({r['dtype']}, conv1d {r['conv1d']}), DDIM "
        f"{r['ddim_steps']} steps, median of {a.iters}"
    )
    print(f"  baseline (in-process jit)   {r['baseline_ms']:9.2f} ms")
    print(f"  exported (RuntimePolicy.infer) {r['exported_ms']:6.2f} ms   ratio {r['exported_over_baseline']:.3f}")
    print(f"  act (+ 640x480 preprocessing)  {r['act_ms']:6.2f} ms   ratio {r['act_over_baseline']:.3f}")
    print(
        f"  act, streaming (T_o {r['obs_horizon']}: encodes the newest step only) {r['act_streaming_ms']:6.2f} ms"
        f"   ratio to act {r['act_streaming_over_act']:.3f}"
    )
    print(f"  encode one arriving step (off the critical path) {r['encode_step_ms']:6.2f} ms")


if __name__ == "__main__":
    main()
