"""`python -m rgbs_jax.experts.evaluate --task T --episodes N --worlds W [--render]`: the scripted
expert's success rate over N seeded episodes (seeds seed .. seed + N - 1), with per-phase
diagnostics of the failures.

Physics and touch only by default (`--render` adds RGB rendering, as in collection). One compiled
rollout serves every batch of W worlds; a batch's last worlds beyond N are run and ignored.
`--physics mujoco` runs the same expert and seeds on MuJoCo C instead (one world at a time; the
fast check on a CPU, see `rgbs_jax.experts.mujoco_check`).

`--expert touch|perfect` picks the expert kind (`rgbs_jax.experts.registry`; default: perfect, as
before), `--noise-share` the touch expert's share of noisy aims. `--blind` is the blind ceiling:
the touch expert with its estimate fixed at the centre of the demonstration range, on the task's
evaluation states (`--states`, default all), reported per region (demonstration range, outer
ring); it never reads the object's pose, so it is occluded by construction:

    python -m rgbs_jax.experts.evaluate --task pick_place --blind --physics mujoco
"""

from __future__ import annotations

import argparse
import collections
import sys
import time

import numpy as np

from envs.tasks import TASKS


def evaluate_expert(
    env,
    episodes: int,
    *,
    seed: int = 0,
    num_steps: int | None = None,
    progress: bool = True,
    expert: str = "perfect",
    **options,
) -> dict:
    """Runs the task's expert for `episodes` seeded episodes in batches of env.num_worlds
    (`expert`, options: the kind and `get_expert` options, see `rgbs_jax.experts.registry`).

    Returns:
      {"success_rate", "episodes", "successes" (list of bool per seed), "seeds",
       "end_phase" (per seed: phase name at the end), "retries" (per seed), "finish_step"
       (per seed: first step the expert finished, -1 if never), "first_success" (per seed, -1)}.
    """
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    from rgbs_jax.experts.rollout import runner_for  # pylint: disable=import-outside-toplevel

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    runner = runner_for(env, expert, **options)
    w = env.config.num_worlds
    steps = num_steps or env.episode_steps
    names = runner.expert.script.phase_names
    out = collections.defaultdict(list)
    batches = range(0, episodes, w)
    t0, t_first = time.perf_counter(), None
    for b in tqdm(batches, desc=f"{env.config.task} expert", unit="batch", disable=not progress):
        seeds = np.arange(seed + b, seed + b + w)
        _, final, _, rec = runner.run(seeds, steps)
        env.check_errors(final)
        if t_first is None:
            t_first = time.perf_counter() - t0  # includes compilation
        n = min(w, episodes - b)
        ok = np.asarray(final.success)[:n]
        phase = np.asarray(rec["phase"])[-1, :n]
        fin = np.asarray(rec["finished"])[:, :n]
        succ = np.asarray(rec["next_success"])[:, :n]
        out["seeds"] += seeds[:n].tolist()
        out["successes"] += ok.astype(bool).tolist()
        out["end_phase"] += [names[p] for p in phase]
        out["retries"] += np.asarray(rec["retries"])[-1, :n].tolist()
        out["finish_step"] += [int(np.argmax(f)) if f.any() else -1 for f in fin.T]
        out["first_success"] += [int(np.argmax(s)) if s.any() else -1 for s in succ.T]
        out["corrections"] += np.asarray(rec["corrections"])[-1, :n].tolist()
        corr = np.asarray(rec["correcting"])[:, :n]
        out["correction_frames"] += corr.sum(0).astype(int).tolist()
        out["steps"] += [int(np.argmax(f)) + 1 if f.any() else steps for f in fin.T]
    res = dict(out)
    total = time.perf_counter() - t0
    res["seconds_first_batch"] = t_first
    res["seconds_total"] = total
    rest = len(batches) - 1
    # world-steps per second after the first (compiling) batch; None if there was only one
    res["steps_per_second"] = (rest * w * steps / (total - t_first)) if rest else None
    res["episodes"] = episodes
    res["success_rate"] = float(np.mean(res["successes"]))
    return res


def format_report(task: str, res: dict) -> str:
    """Human-readable summary: rate, then the failed seeds with their end phase."""
    lines = [f"{task}: success {sum(res['successes'])}/{res['episodes']} = {100 * res['success_rate']:.1f}%"]
    if res.get("seconds_total") is not None:
        sps = res.get("steps_per_second")
        if res.get("seconds_first_batch") is None:  # MuJoCo C: one world at a time
            lines.append(f"  time {res['seconds_total']:.1f} s ({sps:.0f} world-steps/s)")
        else:
            lines.append(
                f"  time {res['seconds_total']:.1f} s (first batch, with compilation, "
                f"{res['seconds_first_batch']:.1f} s)" + (f"; {sps:.0f} world-steps/s after it" if sps else "")
            )
    if "in_demo_range" in res:
        ok, inside = np.asarray(res["successes"]), np.asarray(res["in_demo_range"])
        for name, m in (("demonstration range", inside), ("outer ring", ~inside)):
            if m.any():
                lines.append(f"  {name}: {int(ok[m].sum())}/{int(m.sum())} = {100 * ok[m].mean():.1f}%")
    if res.get("corrections") and any(res["corrections"]):
        c, fr = np.asarray(res["corrections"]), np.asarray(res["correction_frames"])
        st = np.asarray(res["steps"])
        lines.append(
            f"  corrections: >= 1 in {int((c > 0).sum())}/{len(c)} episodes "
            f"({100 * (c > 0).mean():.1f}%), mean {c.mean():.2f}, histogram "
            f"{np.bincount(c).tolist()}; {100 * fr.sum() / st.sum():.1f}% of the frames "
            f"(to the expert's end) in a correction; mean episode {st.mean():.0f} steps"
        )
    fs = [s for s, f in zip(res["first_success"], res["successes"]) if f and s >= 0]
    if fs:
        lines.append(f"  success first reached at step {np.mean(fs):.0f} on average (min {min(fs)}, max {max(fs)})")
    failed = [i for i, ok in enumerate(res["successes"]) if not ok]
    if failed:
        by_phase = collections.Counter(res["end_phase"][i] for i in failed)
        lines.append(f"  failures by final phase: {dict(by_phase)}")
        for i in failed[:20]:
            lines.append(
                f"  seed {res['seeds'][i]}: ended in phase {res['end_phase'][i]!r}, "
                f"retries {res['retries'][i]}, finished at step {res['finish_step'][i]}, "
                f"success ever at step {res['first_success'][i]}"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True, help=f"one of {sorted(TASKS)}")
    p.add_argument(
        "--episodes", type=int, default=None, help="episodes (default 100; with --states: every state of the set)"
    )
    p.add_argument("--worlds", type=int, default=8)
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--steps", type=int, default=None, help="episode length (default: the task's)")
    p.add_argument("--render", action="store_true", help="render RGB and touch (as collection)")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument(
        "--expert",
        choices=("touch", "perfect"),
        default=None,
        help="expert kind (default: perfect; touch with --blind)",
    )
    p.add_argument(
        "--noise-share", type=float, default=0.5, help="touch expert: share of episodes with a noisy aim (default 0.5)"
    )
    p.add_argument(
        "--blind",
        action="store_true",
        help="the blind ceiling: the touch expert aimed at the demonstration range's "
        "centre, on the evaluation states (--states), per region",
    )
    p.add_argument(
        "--states",
        choices=("all", "demo_range", "outer_ring"),
        default=None,
        help="run the task's fixed evaluation states of this set instead of seeded "
        "demonstration-range draws (MuJoCo C only; --blind: default all)",
    )
    p.add_argument(
        "--physics",
        choices=("mjx", "mujoco"),
        default="mjx",
        help="mjx: the batched MJX (MuJoCo Warp) env (default); mujoco: the same model "
        "and expert on MuJoCo C, one world at a time (fast on a CPU)",
    )
    a = p.parse_args(argv)
    if a.task not in TASKS:
        p.error(f"unknown --task {a.task!r}; known: {sorted(TASKS)}")
    if a.episodes is not None and a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    if a.worlds < 1:
        p.error(f"--worlds must be >= 1, got {a.worlds}")
    if not 0.0 <= a.noise_share <= 1.0:
        p.error(f"--noise-share must be in [0, 1], got {a.noise_share}")
    expert = a.expert or ("touch" if a.blind else "perfect")
    if a.blind and expert != "touch":
        p.error("--blind runs the touch expert; drop --expert perfect")
    from rgbs_jax.experts.registry import effective_expert  # pylint: disable=import-outside-toplevel

    if a.blind and effective_expert(a.task, "touch") != "touch":
        p.error(f"--blind: task {a.task!r} has no touch-correcting expert yet")
    options = {"noise_share": a.noise_share, "blind": a.blind}
    states = a.states or ("all" if a.blind else None)
    episodes = a.episodes if (a.episodes is not None or states is not None) else 100
    if a.physics == "mujoco":
        from rgbs_jax.experts.mujoco_check import evaluate_expert_mujoco  # pylint: disable=import-outside-toplevel

        res = evaluate_expert_mujoco(
            a.task, episodes, seed=a.seed, num_steps=a.steps, expert=expert, states=states, **options
        )
        print(format_report(a.task, res))
        return 0
    if states is not None:
        p.error("--states / --blind run on MuJoCo C here: add --physics mujoco")
    from rgbs_jax.sim import make_env  # pylint: disable=import-outside-toplevel

    touch = a.render or effective_expert(a.task, expert) == "touch"
    env = make_env(
        a.task, num_worlds=a.worlds, image_size=a.image_size, tactile=touch, render=a.render, episode_steps=a.steps
    )
    res = evaluate_expert(env, episodes, seed=a.seed, expert=expert, **options)
    print(format_report(a.task, res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
