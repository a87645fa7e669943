"""DP inference at batch 1 against the memory limit: `python -m rgbs_jax.bench.inference`.

    python -m rgbs_jax.bench.inference [--res 224] [--variants f32 bf16 ...] [--runs 20]
                                       [--size paper|tiny] [--profile DIR] [--json OUT]

The paper's DP (Table 6: ResNet-18 shared by 2 cameras, T_o 5, horizon 24, U-Net [512, 1024, 2048],
269.3M U-Net parameters) with freshly initialised weights, on the default device. Measured in the
same run:

  copy     the device's memory bandwidth: a jitted copy of a 1 GiB float32 array, (read + write)
           bytes / s. The floor of one denoising step is the U-Net's weight bytes / that bandwidth
           (each step must read every weight once at batch 1).
  per variant (a dtype, "f32" or "bf16"; a lowering of the U-Net's 1-D convolutions, "xla"
  or "patches" = im2col + one matrix product, `DiffusionConfig.conv1d`; "unroll": ten
  denoising steps per iteration of the sampling loop, `DiffusionConfig.sampler_unroll`; "hoist":
  the step MLP and the FiLM projections computed once per chunk, `DiffusionConfig.hoist_conditioning`;
  "int8": the U-Net's kernels stored in int8 with per-output-channel scales,
  `DiffusionConfig.inference_weights`, its floor computed from its own, smaller weight bytes):
           unet    ms per U-Net evaluation (one denoising step), against the floor (ratio = floor / ms)
           encode  ms of the fusion (2 cameras x T_o ResNet-18 passes), once per chunk
           DDPM-100 and DDIM-10: ms per action chunk (`Policy.predict_action_chunk`), median of R
           error   max and mean |actions - float32 actions| for the same noise (normalized units)

bf16 variants store the weights in bfloat16 once (`Policy.inference_variables`). `--profile DIR`
writes a jax.profiler trace of DDIM-10 for each variant and prints its kernels: GPU time per chunk,
kernel count, and the ten kernels that take longest. Timings exclude compilation (a warm-up call).
"""

from __future__ import annotations

import argparse
import dataclasses
import glob
import gzip
import json
import os
from collections import defaultdict

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax.bench import median_ms as _median_ms
from rgbs_jax.inference import InferenceSettings

VARIANTS = (
    "f32",
    "bf16",
    "f32_patches",
    "bf16_patches",
    "bf16_unroll",
    "bf16_patches_unroll",
    "f32_hoist",
    "bf16_patches_hoist",
    "bf16_patches_int8",
    "bf16_patches_hoist_int8",
)


def copy_bandwidth(nbytes: int = 1 << 30, runs: int = 10) -> float:
    """Bytes moved per second (read + write) by a jitted device-to-device copy."""
    x = jnp.ones((nbytes // 4,), jnp.float32)
    f = jax.jit(lambda a: a + 0.0)
    ms = _median_ms(lambda: f(x), runs)
    return 2 * nbytes / (ms / 1000)


def policy_config(res: int, size: str = "paper"):
    """The paper's DP + RGB-S (or the tiny test size) at res x res pixels."""
    from rgbs_jax.policy import paper_config, tiny_config

    pc = paper_config("dp", "rgbs") if size == "paper" else tiny_config("dp", "rgbs")
    return pc.replace(fusion=pc.fusion.replace(image_size=(res, res)))


def _variant(name: str):
    """(dtype, 1-D convs as patches, unrolled sampling loop, hoisted conditioning, int8 weights)
    of a VARIANTS name."""
    parts = name.split("_")
    return (
        ("bfloat16" if parts[0] == "bf16" else "float32"),
        "patches" in parts,
        "unroll" in parts,
        "hoist" in parts,
        "int8" in parts,
    )


def kernel_summary(trace_dir: str, calls: int) -> dict:
    """GPU kernels of a perfetto trace (jax.profiler, create_perfetto_trace): time per call,
    kernels per call and the ten longest kernels by total time."""
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.trace.json.gz"), recursive=True))
    if not files:
        return {"error": f"no *.trace.json.gz under {trace_dir}"}
    with gzip.open(files[-1]) as f:
        events = json.load(f)
    events = events["traceEvents"] if isinstance(events, dict) else events
    gpu_pids = {
        e["pid"]
        for e in events
        if e.get("ph") == "M"
        and e.get("name") == "process_name"
        and any(s in str(e.get("args", {}).get("name", "")) for s in ("GPU", "gpu", "/device:"))
    }
    total, count = defaultdict(float), defaultdict(int)
    for e in events:
        if e.get("ph") == "X" and e.get("pid") in gpu_pids and "dur" in e:
            total[e["name"]] += e["dur"]
            count[e["name"]] += 1
    busy = sum(total.values())
    top = sorted(total.items(), key=lambda kv: -kv[1])[:10]
    return {
        "gpu_ms_per_call": busy / 1000 / calls,
        "kernels_per_call": sum(count.values()) / calls,
        "top": [{"name": n[:90], "ms_per_call": t / 1000 / calls, "count_per_call": count[n] / calls} for n, t in top],
    }


def bench_variant(
    name: str, res: int, runs: int, reference: dict | None, profile_dir: str | None, size: str = "paper"
) -> dict:
    from rgbs_jax.models import fusion as F
    from rgbs_jax.policy import Policy, count_params

    dtype, patches, unroll, hoist, int8 = _variant(name)
    pc = InferenceSettings(
        dtype=dtype,
        conv1d="patches" if patches else "xla",
        hoist_conditioning=hoist,
        inference_weights="int8" if int8 else "dtype",
    ).apply(policy_config(res, size))
    obs = F.example_obs(pc.fusion, batch=1, obs_steps=pc.obs_horizon)
    obs = dict(
        obs,
        rgb=jax.random.uniform(jax.random.PRNGKey(3), obs["rgb"].shape),
        proprio=jax.random.normal(jax.random.PRNGKey(4), obs["proprio"].shape),
    )
    pol = Policy(pc)
    variables = Policy(policy_config(res, size)).init(jax.random.PRNGKey(0), obs)
    variables = jax.block_until_ready(jax.jit(pol.inference_variables)(variables))
    head_params = variables["head"]["params"]
    unet_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(head_params))
    out = {
        "variant": name,
        "dtype": dtype,
        "conv_1d": "patches" if patches else "xla",
        "unroll": unroll,
        "hoist_conditioning": hoist,
        "inference_weights": "int8" if int8 else "dtype",
        "unet_params": count_params(head_params),
        "unet_weight_bytes": unet_bytes,
    }
    encode = jax.jit(lambda v, o: pol.encode(v, o))
    g = encode(variables, obs)
    x = jnp.zeros((1, pc.action_horizon, pc.action_dim), jnp.float32)
    if hoist:  # one step of the loop: the U-Net given its FiLM projections (computed before the chain)
        from rgbs_jax.models.unet1d import film_tables

        module = pol.head.module
        per_step, per_obs = film_tables(module, variables["head"]["params"], jnp.array([50]), g.reshape(1, -1))
        film = {k: per_step[k][0][None] + per_obs[k] for k in per_step}
        unet = jax.jit(lambda v, x, f: module.apply(v["head"], x, None, None, film=f))
        out["unet_ms"] = _median_ms(lambda: unet(variables, x, film), runs)
    else:
        unet = jax.jit(lambda v, x, g: pol.head.predict(v["head"], x, jnp.full((1,), 50, jnp.int32), g))
        out["unet_ms"] = _median_ms(lambda: unet(variables, x, g), runs)
    out["encode_ms"] = _median_ms(lambda: encode(variables, obs), runs)
    key = jax.random.PRNGKey(1)
    for sampler, k in (("ddpm", 100), ("ddim", 10)):
        pk = pc.with_sampler(sampler, k)
        if unroll:  # DDIM-10 whole, DDPM-100 ten steps per loop iteration
            pk = pk.replace(head_config=dataclasses.replace(pk.head_config, sampler_unroll=10))
        pk = Policy(pk)
        fn = jax.jit(pk.predict_action_chunk)
        label = f"{sampler.upper()}-{k}"
        out[f"{label}_ms"] = _median_ms(lambda: fn(variables, obs, key), runs)
        actions = np.asarray(fn(variables, obs, key), np.float32)
        out.setdefault("actions", {})[label] = actions
        if reference is not None:
            err = np.abs(actions - reference["actions"][label])
            out[f"{label}_max_err"], out[f"{label}_mean_err"] = float(err.max()), float(err.mean())
        if profile_dir and sampler == "ddim":
            d = os.path.join(profile_dir, name)
            with jax.profiler.trace(d, create_perfetto_trace=True):
                for _ in range(5):
                    jax.block_until_ready(fn(variables, obs, key))
            out["profile"] = kernel_summary(d, 5)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.bench.inference", description=__doc__.split("\n\n")[0])
    p.add_argument("--res", type=int, default=224)
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    p.add_argument("--runs", type=int, default=20)
    p.add_argument(
        "--size",
        choices=("paper", "tiny"),
        default="paper",
        help="tiny: the CPU test size (checks the script, not the paper's numbers)",
    )
    p.add_argument("--profile", help="write traces here and print the kernels of each variant")
    p.add_argument("--json", help="also write the results here")
    a = p.parse_args(argv)
    if a.runs < 1:
        p.error(f"--runs must be >= 1, got {a.runs}")
    dev = jax.devices()[0]
    print(
        f"device: {dev.device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
        f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}",
        flush=True,
    )
    bw = copy_bandwidth(runs=a.runs)
    print(f"copy bandwidth (read + write): {bw / 1e12:.2f} TB/s", flush=True)
    results, reference = [], None
    if "f32" not in a.variants[:1]:
        a.variants = ["f32"] + [v for v in a.variants if v != "f32"]  # the error reference first
    for name in a.variants:
        r = bench_variant(name, a.res, a.runs, reference, a.profile, a.size)
        if name == "f32":
            reference = r
        r["floor_ms"] = 1000 * r["unet_weight_bytes"] / bw  # each weight read once, at the copy's rate
        results.append(r)
        err = (
            f", DDPM max err {r['DDPM-100_max_err']:.2e}, DDIM max err {r['DDIM-10_max_err']:.2e}"
            if "DDPM-100_max_err" in r
            else ""
        )
        print(
            f"[{name}] unet {r['unet_ms']:.3f} ms (floor {r['floor_ms']:.3f}, ratio "
            f"{r['floor_ms'] / r['unet_ms']:.2f}), encode {r['encode_ms']:.2f} ms, DDPM-100 "
            f"{r['DDPM-100_ms']:.1f} ms, DDIM-10 {r['DDIM-10_ms']:.2f} ms{err}",
            flush=True,
        )
        if "profile" in r:
            pr = r["profile"]
            if "error" in pr:
                print(f"  profile: {pr['error']}")
            else:
                print(
                    f"  profile DDIM-10: GPU busy {pr['gpu_ms_per_call']:.2f} ms per chunk, "
                    f"{pr['kernels_per_call']:.0f} kernels per chunk"
                )
                for t in pr["top"]:
                    print(f"    {t['ms_per_call']:7.3f} ms  x{t['count_per_call']:5.0f}  {t['name']}")
    print(
        "\n| variant | U-Net step ms | floor ms | floor / step | encoder ms | DDPM-100 ms | "
        "DDIM-10 ms | max error DDPM / DDIM |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        e = f"{r['DDPM-100_max_err']:.1e} / {r['DDIM-10_max_err']:.1e}" if "DDPM-100_max_err" in r else "reference"
        print(
            f"| {r['variant']} | {r['unet_ms']:.3f} | {r['floor_ms']:.3f} | {r['floor_ms'] / r['unet_ms']:.2f} | "
            f"{r['encode_ms']:.2f} | {r['DDPM-100_ms']:.1f} | {r['DDIM-10_ms']:.2f} | {e} |"
        )
    if a.json:
        for r in results:
            r.pop("actions", None)
        with open(a.json, "w") as f:
            json.dump(
                {
                    "device": dev.device_kind,
                    "copy_bytes_per_s": bw,
                    "res": a.res,
                    "size": a.size,
                    "xla_flags": os.environ.get("XLA_FLAGS", ""),
                    "variants": results,
                },
                f,
                indent=2,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
