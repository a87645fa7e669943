"""Simulation throughput: physics and physics + render (+ touch) env steps/s, per physics backend.

    python -m rgbs_jax.bench.sim [--task pick_place] [--worlds 1 256 1024] [--sizes 96 128 224]
                                 [--steps 20] [--physics warp mujoco] [--renderers mjx host]
                                 [--render-threads N] [--quick] [--out FILE.md|FILE.json]

Rows:
  physics    batched physics only (render and touch off): physics steps/s = worlds x substeps x
             control steps / s.
  env        a full control step (25 physics substeps, batch render of both cameras, tactile
             simulation and saliency): env steps/s = worlds x control steps / s.
Each row is run with each `--physics` backend (`EnvConfig.physics`: "warp" = MuJoCo Warp; "mujoco" =
MuJoCo C on the host inside the control step, rendering and touch unchanged; default: both on a
CPU, warp on a GPU); the "x warp" column is a row's env steps/s over the warp row of the same
shape in the same run.
Each env row is also run with each `--renderers` renderer (`EnvConfig.renderer`: "mjx" = MuJoCo
Warp's renderer through MJX's FFI, one serial kernel launch on a CPU; "host" = the same kernels from
a host callback over `--render-threads` CPU threads, `rgbs_jax.sim.crender`; default: both on a CPU,
mjx on a GPU); the "x mjx render" column is a row's env steps/s over the same row rendered by mjx.
The baseline, measured in the same run, is MuJoCo C (`mujoco.mj_step`, one world, one CPU thread)
on the same model: the ratio column is each row's physics steps/s over it.
Timings: the median of `--repeats` timed rollouts (`lax.scan` over the vmapped step, compiled
once, warmed up, `block_until_ready`).
The 128 px rows are the size of ManiSkill3's published GPU figure (15.2k env steps/s with 2 cameras
at 128^2 on an RTX 4090): a number from another simulator and card, for orientation, not a ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.robot import constants as rc


def mujoco_c_steps_per_s(task: str, seconds: float = 2.0) -> float:
    """Baseline: single-world MuJoCo C physics steps/s on this host's CPU."""
    from rgbs_jax.sim.env import make_env  # pylint: disable=import-outside-toplevel

    env = make_env(task, num_worlds=1, image_size=16, tactile=False, render=False)
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(env.qpos_home)
    d.ctrl[:] = d.qpos[: rc.NUM_JOINTS]
    mujoco.mj_forward(m, d)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(100):
            mujoco.mj_step(m, d)
        n += 100
    return n / (time.perf_counter() - t0)


def time_rollout(
    task: str,
    worlds: int,
    size: int,
    steps: int,
    repeats: int,
    *,
    render: bool,
    tactile: bool,
    physics: str = "warp",
    renderer: str = "mjx",
    render_threads: int | None = None,
) -> dict:
    """Times `steps` control steps of `worlds` worlds (a sinusoidal arm motion)."""
    from rgbs_jax.sim.env import make_env, rollout  # pylint: disable=import-outside-toplevel

    t_build = time.perf_counter()
    env = make_env(
        task,
        num_worlds=worlds,
        image_size=size,
        tactile=tactile,
        render=render,
        physics=physics,
        renderer=renderer,
        render_threads=render_threads,
    )
    inits = jnp.asarray(env.task.eval_states[np.arange(worlds) % len(env.task.eval_states)])
    state = env.batch_reset_to(inits)
    home = env.qpos_home[: rc.NUM_JOINTS]

    def policy(s, t):
        wiggle = 0.15 * jnp.sin(0.2 * t.astype(jnp.float32))
        return jnp.broadcast_to(home.at[0].add(wiggle), (worlds, 22))

    run = jax.jit(lambda s: rollout(env, s, policy, steps)[0])
    out = run(state)  # compile + warm-up
    jax.block_until_ready(out.data.qpos)
    compile_s = time.perf_counter() - t_build
    env.check_errors(out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = run(state)
        jax.block_until_ready(out.data.qpos)
        times.append(time.perf_counter() - t0)
    dt = statistics.median(times)
    substeps = env.config.substeps
    threads = env.host_renderer.threads if env.host_renderer is not None else None
    return {
        "kind": "env" if render else "physics",
        "physics": physics,
        "renderer": (renderer if render else None),
        "render_threads": threads,
        "task": task,
        "worlds": worlds,
        "image_size": size if render else None,
        "touch": tactile,
        "steps": steps,
        "seconds": dt,
        "env_steps_per_s": worlds * steps / dt,
        "physics_steps_per_s": worlds * steps * substeps / dt,
        "build_compile_s": compile_s,
    }


def format_table(rows: list[dict], baseline: float, device: str) -> str:
    lines = [
        f"Device: {device}. Baseline: MuJoCo C, 1 world, 1 CPU thread: {baseline:,.0f} physics steps/s.",
        "",
        "| rows | physics | renderer | task | worlds | image | touch | env steps/s | physics steps/s "
        "| x MuJoCo C | x warp | x mjx render |",
        "|---|---|---|---|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    shape = ("kind", "task", "worlds", "image_size", "touch", "steps")
    warp = {tuple(r[k] for k in shape) + (r.get("renderer"),): r for r in rows if r.get("physics", "warp") == "warp"}
    mjx_render = {
        tuple(r[k] for k in shape) + (r.get("physics", "warp"),): r for r in rows if r.get("renderer") == "mjx"
    }
    for r in rows:
        img = f"{r['image_size']}^2" if r["image_size"] else "-"
        ref = warp.get(tuple(r[k] for k in shape) + (r.get("renderer"),))
        ratio = f"{r['env_steps_per_s'] / ref['env_steps_per_s']:.1f}" if ref else "-"
        ref = mjx_render.get(tuple(r[k] for k in shape) + (r.get("physics", "warp"),)) if r.get("renderer") else None
        render_ratio = f"{r['env_steps_per_s'] / ref['env_steps_per_s']:.2f}" if ref else "-"
        renderer = r.get("renderer") or "-"
        if r.get("render_threads"):
            renderer += f" ({r['render_threads']} thr)"
        lines.append(
            f"| {r['kind']} | {r.get('physics', 'warp')} | {renderer} | {r['task']} | {r['worlds']} | "
            f"{img} | {'on' if r['touch'] else 'off'} | {r['env_steps_per_s']:,.1f} | "
            f"{r['physics_steps_per_s']:,.0f} | {r['physics_steps_per_s'] / baseline:.1f} | {ratio} | "
            f"{render_ratio} |"
        )
    return "\n".join(lines)


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="pick_place")
    p.add_argument("--worlds", type=int, nargs="+", default=None)
    p.add_argument("--render-worlds", type=int, nargs="+", default=None)
    p.add_argument("--sizes", type=int, nargs="+", default=None)
    p.add_argument("--steps", type=int, default=None, help="control steps per timed rollout")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--physics",
        nargs="+",
        choices=("warp", "mujoco"),
        default=None,
        help="backends to time (default: warp and mujoco on a CPU, warp on a GPU)",
    )
    p.add_argument(
        "--renderers",
        nargs="+",
        choices=("mjx", "host"),
        default=None,
        help="renderers of the env rows (default: mjx and host on a CPU, mjx on a GPU)",
    )
    p.add_argument(
        "--render-threads",
        type=int,
        default=None,
        help="threads of the host renderer (default: one per available CPU core)",
    )
    p.add_argument("--quick", action="store_true", help="tiny sizes (CPU smoke run)")
    p.add_argument("--out", default=None, help="write the table (.md) or the rows (.json)")
    args = p.parse_args(argv)
    gpu = jax.default_backend() == "gpu"
    if args.quick:
        worlds, rworlds, sizes, steps = [2], [2], [32], 2
    else:
        worlds = [1, 1024, 4096] if gpu else [1, 4]
        rworlds = [256, 1024] if gpu else [2]
        sizes = [96, 128, 224] if gpu else [64]
        steps = 20 if gpu else 3
    worlds = args.worlds or worlds
    rworlds = args.render_worlds or rworlds
    sizes = args.sizes or sizes
    steps = args.steps or steps
    for name, vals in (("worlds", worlds), ("render-worlds", rworlds), ("sizes", sizes)):
        if any(v < 1 for v in vals):
            raise SystemExit(f"--{name} values must be positive, got {vals}")
    device = f"{jax.devices()[0].device_kind} ({jax.default_backend()})"
    baseline = mujoco_c_steps_per_s(args.task)
    backends = args.physics or (["warp"] if gpu else ["warp", "mujoco"])
    renderers = args.renderers or (["mjx"] if gpu else ["mjx", "host"])
    if args.render_threads is not None and args.render_threads < 1:
        raise SystemExit(f"--render-threads must be positive, got {args.render_threads}")
    rows = []
    for w in worlds:
        for phys in backends:
            rows.append(time_rollout(args.task, w, 16, steps, args.repeats, render=False, tactile=False, physics=phys))
            print(format_table(rows, baseline, device).splitlines()[-1], flush=True)
    for size in sizes:
        for w in rworlds:
            for phys in backends:
                for renderer in renderers:
                    rows.append(
                        time_rollout(
                            args.task,
                            w,
                            size,
                            steps,
                            args.repeats,
                            render=True,
                            tactile=True,
                            physics=phys,
                            renderer=renderer,
                            render_threads=args.render_threads,
                        )
                    )
                    print(format_table(rows, baseline, device).splitlines()[-1], flush=True)
    table = format_table(rows, baseline, device)
    print(table)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            if args.out.endswith(".json"):
                json.dump({"device": device, "baseline_mujoco_c": baseline, "rows": rows}, f, indent=1)
            else:
                f.write(table + "\n")
    return table


if __name__ == "__main__":
    main()
