"""Training and evaluation throughput, DP inference latency: `python -m rgbs_jax.bench.train`.

    python -m rgbs_jax.bench.train [--configs cpu paper] [--dtypes float32 bfloat16] [--train-steps N]
                                   [--eval-worlds W] [--eval-steps T] [--latency-runs R] [--skip-eval]
                                   [--no-host-baseline] [--json OUT]
    python -m rgbs_jax.bench.train --scaling [--configs paper] [--eval-worlds W_PER_DEVICE]
    python -m rgbs_jax.bench.train --seeds 1 2 3 4 [--configs gpu] [--train-steps N]
    python -m rgbs_jax.bench.train --eval-policies 3 [--configs gpu] [--eval-worlds W] [--eval-steps T]

Per config ("cpu": the CPU preset; "paper": the paper's DP, Table 6; default both on a GPU, "cpu"
only on a CPU), on the default device(s), each against a baseline measured in the same run:

  train     steps/s of the jitted training step (batch sampled on device, `train._build`) vs. a
            host data loader feeding the same jitted update (NumPy gather of the windows and
            normalization, `device_put` each step): ratio = on-device / host-loader.
  eval      env-steps/s (worlds x steps / s) of the closed-loop rollout with policy inference
            (`evaluate.make_rollout`) vs. the same env rolled out with a constant action (physics,
            touch, render only): ratio = with policy / physics only (<= 1: the policy's cost).
  latency   ms per action chunk (batch 1, median of R runs) of DP sampling with DDPM-100 and DDIM-10
            vs. the paper's 85 ms per step on an RTX 4090: ratio = 85 / ours (> 1: faster).

`--seeds K ...`: training steps/s of K seeds in one program (parameters, optimizer state and
sampling keys on a leading seed axis, `train.make_seeds_step`) against K sequential runs of one
seed's step, measured in the same run (issue 14).

`--scaling` (several devices): training steps/s at the config's global batch on 1, 2, 4, ... of
the local devices (speed-up and efficiency = speed-up / devices against 1 device in the same run)
and sharded evaluation env-steps/s with `--eval-worlds` worlds per device (GPUs only).

Training and evaluation run on synthetic data / freshly initialised weights: throughput does not
depend on the values. Timings exclude compilation (one warm-up call) and use block_until_ready.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax import train as T
from rgbs_jax.bench import median_ms
from rgbs_jax.config import PRESETS, load_config

PAPER_DP_MS = 85.0  # paper Sec. 5 / App.: DP inference per step, RTX 4090


def _synthetic_dataset(path: str, image_size: int, episodes: int = 3, length: int = 40, contacts: int = 64):
    from envs.robot import constants as rc
    from rgbs_jax.data.storage import DatasetSchema, DatasetWriter

    schema = DatasetSchema(
        task="pick_place",
        camera_names=tuple(rc.CAMERA_NAMES),
        image_size=(image_size, image_size),
        num_contacts=contacts,
        tactile_node_names=tuple(rc.TACTILE_NODE_NAMES),
        init_state_dim=2,
    )
    rng = np.random.default_rng(0)
    f, c = 1.2 * image_size, (image_size - 1) / 2
    K = np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]])
    with DatasetWriter(path, schema, {"collector": "bench"}) as w:
        for e in range(episodes):
            mask = rng.random((length, contacts)) < 0.3
            w.append_episode(
                {
                    "rgb": rng.integers(0, 256, (length, 2, image_size, image_size, 3), dtype=np.uint8),
                    "proprio": rng.normal(size=(length, rc.NUM_JOINTS)).astype(np.float32),
                    "action": rng.normal(size=(length, rc.NUM_JOINTS)).astype(np.float32),
                    "tactile": np.abs(rng.normal(size=(length, rc.NUM_TACTILE_NODES))).astype(np.float32),
                    "contact_pos": rng.uniform(-0.2, 0.2, (length, contacts, 3)).astype(np.float32),
                    "contact_force": np.zeros((length, contacts, 3), np.float32),
                    "contact_mag": (np.abs(rng.normal(size=(length, contacts))) * mask).astype(np.float32),
                    "contact_mask": mask,
                },
                {
                    "K": np.stack([K, K]),
                    "R": np.stack([np.eye(3)] * 2),
                    "t": np.array([[0, 0, 1.0]] * 2),
                    "seed": e,
                    "init_state": np.zeros(2),
                    "task": "pick_place",
                },
            )
    return path


def _bench_config(name: str, tmp: str, dtype: str | None = None, extra_sets=()):
    """The preset `name` (networks computing in `dtype`, None: the preset's; `extra_sets` as
    `--set`) with a synthetic dataset of its image size written under `tmp` (once per preset)."""
    sets = [f"runs_dir={tmp}", "name=bench"] + ([f"policy.dtype={dtype}"] if dtype else []) + list(extra_sets)
    cfg = load_config(name, sets=sets)
    ds = os.path.join(tmp, f"{name}.zarr")
    if not os.path.exists(ds):
        _synthetic_dataset(ds, cfg.data.image_size)
    return load_config(name, sets=sets + [f"data.dataset={ds}"]), ds


# Dense bfloat16 tensor-core peaks (FLOP/s), from the vendors' data sheets, for the MFU column.
BF16_PEAK = {"NVIDIA H100 80GB HBM3": 989.4e12, "NVIDIA H100": 989.4e12, "NVIDIA H200": 989.4e12}


def step_flops(step_fn, *args) -> float | None:
    """FLOPs of one call of the jitted `step_fn` from XLA's cost analysis (forward, backward and
    optimizer: 2 per multiply-add): of the lowered HLO where the backend analyses it (the CPU),
    else of the compiled program (on the GPU; a hit in the persistent compilation cache once the
    step has run), else of the step lowered for the CPU. None where XLA gives none."""
    lowered = step_fn.lower(*args)
    analyses = (
        lowered.cost_analysis,
        lambda: lowered.compile().cost_analysis(),
        # the same HLO lowered for the CPU, whose client always analyses it
        lambda: step_fn.trace(*args).lower(lowering_platforms=("cpu",)).cost_analysis(),
    )
    for analyse in analyses:
        try:
            cost = analyse()
        except Exception:  # noqa: BLE001  (not analysed on this backend: try the next)
            continue
        if isinstance(cost, (list, tuple)):
            cost = cost[0] if cost else None
        flops = (cost or {}).get("flops")
        if flops:
            return float(flops)
    return None


def mfu(flops: float | None, steps_per_s: float, device_kind: str) -> float | None:
    """Model FLOPs utilisation: flops per step x steps/s over the card's bf16 peak."""
    peak = BF16_PEAK.get(device_kind)
    return flops * steps_per_s / peak if flops and peak else None


def _time(fn, n: int) -> float:
    """Seconds per call over n calls (fn returns something to block on)."""
    jax.block_until_ready(fn())
    t0 = time.perf_counter()
    for _ in range(n):
        out = fn()
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / n


def _host_batch(host, ids, normalizer, n_obs):
    """NumPy version of `gather_windows` (the host-loader baseline)."""
    e = host["window_episode"][ids]
    s, end = host["episode_start"][e], host["episode_end"][e]
    pos = host["window_start"][ids][:, None] + np.arange(host["horizon"])[None]
    frames = np.clip(pos, s[:, None], end[:, None] - 1)
    of = frames[:, :n_obs]
    stats = {k: {n: np.asarray(v) for n, v in d.items()} for k, d in normalizer.stats.items()}
    norm = lambda k, x: x * stats[k]["scale"] + stats[k]["offset"]  # noqa: E731
    obs = {
        "rgb": host["rgb"][of].astype(np.float32) / 255.0,
        "proprio": norm("proprio", host["proprio"][of]),
        "tactile": norm("tactile", host["tactile"][of]),
        "contact_pos": host["contact_pos"][of],
        "contact_mag": host["contact_mag"][of],
        "contact_mask": host["contact_mask"][of],
    }
    return {
        "obs": obs,
        "action": norm("action", host["action"][frames]),
        "is_pad": (pos < s[:, None]) | (pos >= end[:, None]),
        "camera": {"K": host["K"][e], "R": host["R"][e], "t": host["t"][e]},
        "episode": e,
        "step": pos[:, n_obs - 1] - s,
    }


def bench_train(cfg, dataset: str, steps: int, devices=None, baseline: bool = True) -> dict:
    _, normalizer, dd = T.load_data(cfg, dataset)
    mesh = T.make_mesh(devices)
    dd, normalizer = T.replicate(dd, mesh), T.replicate(normalizer, mesh)
    policy, init_host, step_fn = T._build(cfg, dd, normalizer, mesh)
    holder = {"s": T.replicate(init_host, mesh)}

    def device_step():
        holder["s"], m = step_fn(holder["s"], dd, normalizer)
        return m["train/loss"]

    sec = _time(device_step, steps)
    flops = step_flops(step_fn, holder["s"], dd, normalizer)
    kind = jax.devices()[0].device_kind
    speed = {
        "steps_per_s": 1 / sec,
        "flops_per_step": flops,
        "mfu": mfu(flops, 1 / sec, kind),
        "dtype": cfg.policy_config.dtype,
    }
    if not baseline:
        return {**speed, "ema_variables": T.variables_of(init_host.ema, init_host.extra), "normalizer": normalizer}
    # baseline: host loader + the same update, jitted with the state donated
    tx = T.make_optimizer(cfg, policy.trainable_mask(init_host.params))
    update = jax.jit(T.make_update(cfg, policy, tx), donate_argnums=(0,))
    host = {k: np.asarray(v) for k, v in dd.data.items()}
    for k in ("window_episode", "window_start", "episode_start", "episode_end", "K", "R", "t"):
        host[k] = np.asarray(getattr(dd, k))
    host["horizon"] = dd.horizon
    rng = np.random.default_rng(0)
    holder["s"] = T.replicate(init_host, mesh)
    n_obs, B = cfg.policy_config.obs_horizon, cfg.train.batch_size

    def host_step():
        ids = rng.integers(0, host["window_start"].shape[0], B)
        raw = jax.device_put(_host_batch(host, ids, normalizer, n_obs))
        holder["s"], m = update(holder["s"], raw)
        return m["train/loss"]

    base = _time(host_step, steps)
    return {
        **speed,
        "baseline_steps_per_s": 1 / base,
        "ratio": base / sec,
        "ema_variables": T.variables_of(init_host.ema, init_host.extra),
        "normalizer": normalizer,
    }


def bench_seeds(cfg, dataset: str, steps: int, ks=(1, 2, 3, 4)) -> list[dict]:
    """Training steps/s of K seeds in one program (`train.make_seeds_step`, the seed axis vmapped)
    against one run's own step (`train._build`, no seed axis), measured in the same run: K
    sequential runs take K x its time per step; ratio = that / the K-seed step's time (> 1: the
    seed axis saves time)."""
    _, normalizer, dd = T.load_data(cfg, dataset)
    mesh = T.make_mesh(None)
    dd, normalizer = T.replicate(dd, mesh), T.replicate(normalizer, mesh)
    policy, init_host, one_step = T._build(cfg, dd, normalizer, mesh)  # one run's own step
    one_holder = {"s": T.replicate(init_host, mesh)}

    def run_one():
        one_holder["s"], m = one_step(one_holder["s"], dd, normalizer)
        return m["train/loss"]

    single = _time(run_one, steps)
    one_holder.clear()  # frees the one run's state before the K-seed states
    rows = []
    for k in ks:
        state, tx = T.seed_states(cfg, policy, dd, normalizer, range(k))
        step = T.make_train_step(cfg, policy, tx, mesh)
        fn = jax.jit(T.make_seeds_step(step), donate_argnums=(0,))
        holder = {"s": T.replicate(state, mesh)}

        def run():
            holder["s"], m = fn(holder["s"], dd, normalizer)
            return m["train/loss"]

        sec = _time(run, steps)
        rows.append(
            {
                "seeds": k,
                "step_s": sec,
                "seed_steps_per_s": k / sec,
                "sequential_step_s": k * single,
                "ratio": k * single / sec,
            }
        )
        print(
            f"[seeds] {k} seed(s): {k / sec:.2f} seed-steps/s ({1 / sec:.2f} steps/s); "
            f"{k} sequential runs: {1 / single:.2f} seed-steps/s; ratio {k * single / sec:.2f}x",
            flush=True,
        )
        holder.clear()  # frees these K states before the next K's
    return rows


def initial_variables(cfg, dataset: str):
    """Freshly initialised EMA variables and the dataset's normalizer, without a training step
    (`--skip-train`: evaluation throughput does not depend on the weights' values)."""
    _, normalizer, dd = T.load_data(cfg, dataset)
    mesh = T.make_mesh(None)
    dd, normalizer = T.replicate(dd, mesh), T.replicate(normalizer, mesh)
    _, init_host, _ = T._build(cfg, dd, normalizer, mesh)
    return T.variables_of(init_host.ema, init_host.extra), normalizer


def bench_eval(cfg, variables, normalizer, worlds: int, steps: int, devices=None, baseline: bool = True) -> dict:
    from rgbs_jax import evaluate as E
    from rgbs_jax.policy import Policy
    from rgbs_jax.sim import env as env_lib
    from rgbs_jax.sim import make_env

    pc = cfg.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps)
    env = make_env(
        cfg.task,
        num_worlds=worlds,
        image_size=cfg.data.image_size,
        saliency_config=cfg.saliency,
        devices=devices,
        physics=cfg.physics,
    )
    from envs.tasks import get_task

    states = get_task(cfg.task).eval_states
    init = jnp.asarray(np.resize(states, (worlds, 2)), jnp.float32)
    occl = jnp.asarray(np.arange(worlds) % 2 == 1)
    run = E.make_rollout(env, Policy(pc), cfg, normalizer, steps, (0,), steps)
    with_policy = _time(lambda: run(variables, init, occl, jax.random.PRNGKey(0))["success"], 1)
    policy_name = f"{pc.head_config.sampler}-{pc.head_config.num_inference_steps or pc.head_config.num_train_timesteps}"
    if not baseline:
        return {"env_steps_per_s": worlds * steps / with_policy, "policy": policy_name}
    from envs.robot import constants as rc

    home = env.qpos_home[: rc.NUM_JOINTS]

    @jax.jit
    def physics_only(s0):
        s, _ = env_lib.rollout(env, s0, lambda s, t: jnp.broadcast_to(home, (s.step.shape[0], rc.NUM_JOINTS)), steps)
        return s.ever_success

    s0 = env.batch_reset_to(init, occl)
    base = _time(lambda: physics_only(s0), 1)
    return {
        "env_steps_per_s": worlds * steps / with_policy,
        "baseline_env_steps_per_s": worlds * steps / base,
        "ratio": base / with_policy,
        "policy": policy_name,
    }


def bench_eval_policies(cfg, variables, normalizer, worlds: int, steps: int, ks=(1, 3)) -> list[dict]:
    """Closed-loop env-steps/s of K policies in one rollout (`make_rollout(policies=K)`, K x
    `worlds` worlds, the policies vmapped over their stacked weights) against K sequential
    rollouts of one policy on `worlds` worlds, measured in the same run (ratio > 1: batching the
    seeds' evaluations saves time). The K policies are copies of one set of weights (the speed
    does not depend on their values)."""
    from envs.tasks import get_task
    from rgbs_jax import evaluate as E
    from rgbs_jax.policy import Policy
    from rgbs_jax.sim import make_env

    pc = cfg.policy_config.with_sampler(cfg.eval.sampler, cfg.eval.num_inference_steps)
    states = get_task(cfg.task).eval_states
    rows, single = [], None
    for k in sorted(set([1, *ks])):
        n = k * worlds
        env = make_env(
            cfg.task, num_worlds=n, image_size=cfg.data.image_size, saliency_config=cfg.saliency, physics=cfg.physics
        )
        init = jnp.asarray(np.resize(states, (n, 2)), jnp.float32)
        occl = jnp.asarray(np.arange(n) % 2 == 1)
        run = E.make_rollout(env, Policy(pc), cfg, normalizer, steps, (0,), steps, policies=k)
        v = variables if k == 1 else jax.tree_util.tree_map(lambda x: jnp.stack([x] * k), variables)
        compiled = run.compile(v, init, occl, jax.random.PRNGKey(0))
        sec = _time(lambda: compiled(v, init, occl, jax.random.PRNGKey(0))["success"], 2)
        if k == 1:
            single = sec
        rows.append(
            {
                "policies": k,
                "worlds": n,
                "run_s": sec,
                "env_steps_per_s": n * steps / sec,
                "sequential_s": k * single,
                "ratio": k * single / sec,
            }
        )
        print(
            f"[eval-policies] {k} policies x {worlds} worlds: {sec:.2f} s per rollout; {k} sequential "
            f"rollouts: {k * single:.2f} s; ratio {k * single / sec:.2f}x",
            flush=True,
        )
    return rows


def bench_latency(cfg, runs: int) -> list[dict]:
    from rgbs_jax.models import fusion as F
    from rgbs_jax.policy import Policy

    out = []
    pc0 = cfg.policy_config
    obs = F.example_obs(pc0.fusion, batch=1, obs_steps=pc0.obs_horizon)
    variables = None
    for sampler, k in (("ddpm", 100), ("ddim", 10)):
        pc = pc0.replace(head_config=dataclasses.replace(pc0.head_config, sampler=sampler, num_inference_steps=k))
        pol = Policy(pc)
        if variables is None:  # as inference reads them (bf16 layer weights for a bf16 head)
            variables = pol.inference_variables(jax.jit(pol.init)(jax.random.PRNGKey(0), obs))
        fn = jax.jit(pol.predict_action_chunk)
        key = jax.random.PRNGKey(1)
        ms = median_ms(lambda: fn(variables, obs, key), runs)
        out.append({"sampler": f"{sampler.upper()}-{k}", "ms": ms, "ratio_vs_paper": PAPER_DP_MS / ms})
    return out


def _device_counts(n: int) -> list[int]:
    counts = [1]
    while counts[-1] * 2 <= n:
        counts.append(counts[-1] * 2)
    return counts + ([n] if counts[-1] != n else [])


def bench_scaling(name: str, train_steps: int, worlds_per_device: int, eval_steps: int, skip_eval: bool) -> list[dict]:
    """Data-parallel training steps/s at the config's global batch (strong scaling) and sharded
    evaluation env-steps/s at a fixed number of worlds per device (weak scaling) on 1, 2, 4, ...
    of the local devices; baseline: 1 device in the same run."""
    devs = jax.local_devices()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cfg, ds = _bench_config(name, tmp)
        can_eval = not skip_eval and all(d.platform == "gpu" for d in devs)
        if not skip_eval and not can_eval:
            print("scaling: evaluation rows skipped (sharded rendering needs GPUs)")
        for n in _device_counts(len(devs)):
            if cfg.train.batch_size % n:
                print(f"scaling: {n} devices skipped (batch {cfg.train.batch_size} is not divisible)")
                continue
            tr = bench_train(cfg, ds, train_steps, devices=devs[:n], baseline=False)
            row = {"devices": n, "train_steps_per_s": tr["steps_per_s"]}
            if can_eval:
                ev = bench_eval(
                    cfg,
                    tr["ema_variables"],
                    tr["normalizer"],
                    worlds_per_device * n,
                    eval_steps,
                    devices=devs[:n],
                    baseline=False,
                )
                row["eval_worlds"] = worlds_per_device * n
                row["eval_env_steps_per_s"] = ev["env_steps_per_s"]
            base = rows[0] if rows else row
            row["train_speedup"] = row["train_steps_per_s"] / base["train_steps_per_s"]
            row["train_efficiency"] = row["train_speedup"] / n
            if "eval_env_steps_per_s" in row:
                row["eval_speedup"] = row["eval_env_steps_per_s"] / base["eval_env_steps_per_s"]
                row["eval_efficiency"] = row["eval_speedup"] / n
            rows.append(row)
            print(
                f"[{name}] {n} device(s): train {row['train_steps_per_s']:.3f} steps/s "
                f"(x{row['train_speedup']:.2f}, efficiency {row['train_efficiency']:.2f})"
                + (
                    f"; eval {row['eval_worlds']} worlds {row['eval_env_steps_per_s']:.1f} env-steps/s "
                    f"(x{row['eval_speedup']:.2f}, efficiency {row['eval_efficiency']:.2f})"
                    if "eval_speedup" in row
                    else ""
                ),
                flush=True,
            )
    print(
        f"\n| devices | train steps/s (batch {cfg.train.batch_size}) | speed-up | efficiency | "
        f"eval worlds | eval env-steps/s | speed-up | efficiency |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        ev = (
            f"{r['eval_worlds']} | {r['eval_env_steps_per_s']:.1f} | {r['eval_speedup']:.2f}x | "
            f"{r['eval_efficiency']:.2f}"
            if "eval_speedup" in r
            else "- | - | - | -"
        )
        print(
            f"| {r['devices']} | {r['train_steps_per_s']:.3f} | {r['train_speedup']:.2f}x | "
            f"{r['train_efficiency']:.2f} | {ev} |"
        )
    return rows


def _per_config_table(a, measure, header: str, row) -> int:
    """Runs `measure(cfg, dataset, gpu) -> rows` for each of --configs (default: gpu on a GPU, cpu
    without one) and prints one markdown table of `row(r)` cells (and --json)."""
    dev = jax.devices()[0]
    print(f"device: {dev.device_kind} ({jax.default_backend()}), jax {jax.__version__}")
    gpu = jax.default_backend() != "cpu"
    out = {"device": dev.device_kind, "configs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.configs or (["gpu"] if gpu else ["cpu"]):
            cfg, ds = _bench_config(name, tmp, (a.dtypes or [None])[0], a.set)
            out["configs"][name] = measure(cfg, ds, gpu)
    print("\n" + header)
    print("|---" + "|---:" * (header.count("|") - 2) + "|")
    for name, rows in out["configs"].items():
        for r in rows:
            print(f"| {name} | {row(r)} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.bench.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--configs", nargs="+", choices=PRESETS)
    p.add_argument("--train-steps", type=int, default=10)
    p.add_argument("--eval-worlds", type=int, default=None, help="default 8 on CPU, 64 on GPU")
    p.add_argument("--eval-steps", type=int, default=None, help="default 16 on CPU, 64 on GPU")
    p.add_argument("--latency-runs", type=int, default=5)
    p.add_argument(
        "--skip-train",
        action="store_true",
        help="no training rows: evaluate freshly initialised weights (saves two compilations)",
    )
    p.add_argument("--skip-eval", action="store_true")
    p.add_argument("--skip-latency", action="store_true")
    p.add_argument(
        "--scaling", action="store_true", help="instead: training and sharded evaluation on 1, 2, 4, ... local devices"
    )
    p.add_argument(
        "--dtypes",
        nargs="+",
        choices=("float32", "bfloat16"),
        help="the networks' computation dtype(s) to measure (policy.dtype; default: the preset's)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config overrides of every measured config (as python -m rgbs_jax.train)",
    )
    p.add_argument(
        "--no-host-baseline",
        action="store_true",
        help="skip the host-loader baseline (one compilation fewer per config)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        metavar="K",
        help="instead: K seeds trained in one program (the seed axis vmapped) against "
        "K sequential runs, for each K given (issue 14)",
    )
    p.add_argument(
        "--eval-policies",
        type=int,
        nargs="+",
        metavar="K",
        help="instead: closed-loop evaluation of K policies in one rollout against K sequential "
        "rollouts, for each K given (issue 14; --eval-worlds worlds per policy)",
    )
    p.add_argument("--json", help="also write the results here")
    a = p.parse_args(argv)
    if a.eval_policies:
        if min(a.eval_policies) < 1:
            p.error(f"--eval-policies must be >= 1, got {a.eval_policies}")

        def measure(cfg, ds, gpu):
            variables, normalizer = initial_variables(cfg, ds)
            return bench_eval_policies(
                cfg,
                variables,
                normalizer,
                a.eval_worlds or (64 if gpu else 2),
                a.eval_steps or (64 if gpu else 4),
                a.eval_policies,
            )

        return _per_config_table(
            a,
            measure,
            "| config | policies K | worlds | s per rollout | K sequential rollouts, s | ratio |",
            lambda r: (
                f"{r['policies']} | {r['worlds']} | {r['run_s']:.2f} | {r['sequential_s']:.2f} | {r['ratio']:.2f}x"
            ),
        )
    if a.seeds:
        if min(a.seeds) < 1:
            p.error(f"--seeds must be >= 1, got {a.seeds}")
        return _per_config_table(
            a,
            lambda cfg, ds, gpu: bench_seeds(cfg, ds, a.train_steps, sorted(set([1] + a.seeds))),
            "| config | seeds K | seed-steps/s | K sequential runs, seed-steps/s | ratio |",
            lambda r: (
                f"{r['seeds']} | {r['seed_steps_per_s']:.2f} | "
                f"{1 / (r['sequential_step_s'] / r['seeds']):.2f} | {r['ratio']:.2f}x"
            ),
        )
    if a.scaling:
        dev = jax.devices()[0]
        print(
            f"device: {len(jax.local_devices())} x {dev.device_kind} ({jax.default_backend()}), jax {jax.__version__}"
        )
        gpu = jax.default_backend() != "cpu"
        out = {"device": dev.device_kind, "configs": {}}
        for name in a.configs or (["paper"] if gpu else ["cpu"]):
            out["configs"][name] = bench_scaling(
                name,
                a.train_steps,
                a.eval_worlds or (64 if gpu else 4),
                a.eval_steps or (64 if gpu else 4),
                a.skip_eval,
            )
        if a.json:
            with open(a.json, "w") as f:
                json.dump(out, f, indent=2)
        return 0
    gpu = jax.default_backend() != "cpu"
    configs = a.configs or (["cpu", "paper"] if gpu else ["cpu"])
    worlds = a.eval_worlds or (64 if gpu else 8)
    esteps = a.eval_steps or (64 if gpu else 16)
    dev = jax.devices()[0]
    print(f"device: {len(jax.devices())} x {dev.device_kind} ({jax.default_backend()}), jax {jax.__version__}")
    results = {"device": dev.device_kind, "num_devices": len(jax.devices()), "configs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name in configs:
            for dtype in a.dtypes or [None]:
                cfg, ds = _bench_config(name, tmp, dtype, a.set)
                label = f"{name} {cfg.policy_config.dtype}"
                r = {}
                if a.skip_train:
                    variables, normalizer = initial_variables(cfg, ds)
                else:
                    r["train"] = bench_train(cfg, ds, a.train_steps, baseline=not a.no_host_baseline)
                    variables, normalizer = r["train"].pop("ema_variables"), r["train"].pop("normalizer")
                    tr = r["train"]
                    base = (
                        f"host-loader baseline {tr['baseline_steps_per_s']:.3f}; ratio {tr['ratio']:.2f}x"
                        if "ratio" in tr
                        else "no host-loader baseline"
                    )
                    util = (
                        f", {tr['flops_per_step'] / 1e12:.2f} TFLOP per step, MFU {100 * tr['mfu']:.1f} % "
                        f"of the bf16 peak"
                        if tr["mfu"] is not None
                        else ""
                    )
                    print(
                        f"[{label}] train  batch {cfg.train.batch_size}: {tr['steps_per_s']:.3f} steps/s "
                        f"({base}){util}",
                        flush=True,
                    )
                if not a.skip_eval:
                    r["eval"] = bench_eval(cfg, variables, normalizer, worlds, esteps)
                    ev = r["eval"]
                    print(
                        f"[{label}] eval   {worlds} worlds x {esteps} steps, {ev['policy']}: "
                        f"{ev['env_steps_per_s']:.1f} env-steps/s (physics-only baseline "
                        f"{ev['baseline_env_steps_per_s']:.1f}; ratio {ev['ratio']:.2f})",
                        flush=True,
                    )
                if not a.skip_latency:
                    r["latency"] = bench_latency(cfg, a.latency_runs)
                    for row in r["latency"]:
                        print(
                            f"[{label}] latency {row['sampler']:>8s}: {row['ms']:.1f} ms per chunk "
                            f"(paper {PAPER_DP_MS:.0f} ms on RTX 4090; ratio {row['ratio_vs_paper']:.2f}x)"
                        )
                results["configs"][label] = r
    print(
        "\n| config | train steps/s | MFU (bf16 peak) | host-loader | ratio | eval env-steps/s | physics-only | "
        "ratio | DDPM-100 ms | DDIM-10 ms | vs 85 ms (DDPM / DDIM) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, r in results["configs"].items():
        tr, ev, lat = r.get("train"), r.get("eval"), r.get("latency")
        trs = "- | - | - | -"
        if tr:
            m = f"{100 * tr['mfu']:.1f} %" if tr["mfu"] is not None else "-"
            hb = f"{tr['baseline_steps_per_s']:.3f} | {tr['ratio']:.2f}x" if "ratio" in tr else "- | -"
            trs = f"{tr['steps_per_s']:.3f} | {m} | {hb}"
        evs = (
            f"{ev['env_steps_per_s']:.1f} | {ev['baseline_env_steps_per_s']:.1f} | {ev['ratio']:.2f}"
            if ev
            else "- | - | -"
        )
        ls = (
            f"{lat[0]['ms']:.1f} | {lat[1]['ms']:.1f} | {lat[0]['ratio_vs_paper']:.2f}x / {lat[1]['ratio_vs_paper']:.2f}x"
            if lat
            else "- | - | -"
        )
        print(f"| {name} | {trs} | {evs} | {ls} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
