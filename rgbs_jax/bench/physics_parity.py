"""The two physics backends through a grasp: the scripted expert's success and final object pose.

    python -m rgbs_jax.bench.physics_parity [--task pick_place] [--episodes 16] [--worlds 16]
                                            [--steps 200] [--backends mujoco warp] [--out FILE.json]

Runs the task's expert (`rgbs_jax.experts.rollout.runner_for`) on the same episode seeds (same
initial states, same expert noise) with each `EnvConfig.physics` backend, physics and touch only
(no rendering: the expert reads the state), and reports per backend the success rate and wall
time, and between the first two backends the per-episode success agreement and the final object
position difference (mean, max over episodes). Contact makes the trajectories diverge (float32
Warp against float64 MuJoCo C), so agreement is statistical, not per step.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def run_backend(task: str, physics: str, seeds: np.ndarray, worlds: int, steps: int) -> dict:
    from rgbs_jax.experts.rollout import runner_for  # pylint: disable=import-outside-toplevel
    from rgbs_jax.sim import make_env  # pylint: disable=import-outside-toplevel

    env = make_env(task, num_worlds=worlds, image_size=16, tactile=True, render=False, physics=physics)
    runner = runner_for(env)
    success, ever, obj_pos, seconds = [], [], [], []
    for b in range(0, len(seeds), worlds):
        batch = seeds[b : b + worlds]
        pad = np.concatenate([batch, batch[-1] + 1 + np.arange(worlds - len(batch))])
        t0 = time.perf_counter()
        _, final, _, rec = runner.run(pad, steps)
        env.check_errors(final)
        seconds.append(time.perf_counter() - t0)
        n = len(batch)
        success += np.asarray(final.success)[:n].astype(bool).tolist()
        ever += np.asarray(rec["next_success"]).any(axis=0)[:n].astype(bool).tolist()
        body = env.mj_model.body(env.task.object_body).id
        obj_pos.append(np.asarray(final.data.xpos)[:n, body])
    return {
        "physics": physics,
        "success": success,
        "ever_success": ever,
        "object_pos": np.concatenate(obj_pos).tolist(),
        "seconds_per_batch": seconds,
        "success_rate": float(np.mean(success)),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="pick_place")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--worlds", type=int, default=16)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backends", nargs="+", default=["mujoco", "warp"])
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    seeds = np.arange(a.seed, a.seed + a.episodes)
    res = {}
    for phys in a.backends:
        res[phys] = run_backend(a.task, phys, seeds, a.worlds, a.steps)
        r = res[phys]
        print(
            f"{a.task} {phys}: success {sum(r['success'])}/{a.episodes}, ever {sum(r['ever_success'])}; "
            f"seconds per batch {[round(s, 1) for s in r['seconds_per_batch']]}",
            flush=True,
        )
    if len(a.backends) >= 2:
        x, y = (res[b] for b in a.backends[:2])
        agree = np.mean(np.asarray(x["success"]) == np.asarray(y["success"]))
        dpos = np.linalg.norm(np.asarray(x["object_pos"]) - np.asarray(y["object_pos"]), axis=-1)
        res["compare"] = {
            "success_agreement": float(agree),
            "success_rate_difference": x["success_rate"] - y["success_rate"],
            "object_pos_diff_mean_m": float(dpos.mean()),
            "object_pos_diff_median_m": float(np.median(dpos)),
            "object_pos_diff_max_m": float(dpos.max()),
        }
        print(f"{a.backends[0]} vs {a.backends[1]}: {json.dumps(res['compare'])}")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"task": a.task, "seeds": seeds.tolist(), "steps": a.steps, **res}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
