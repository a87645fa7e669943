"""The touch expert in the batched MJX env (MuJoCo Warp on the CPU) against MuJoCo C, same seeds:
per seed, success and corrections in each backend."""
import sys
import time

import numpy as np

from rgbs_jax.experts.evaluate import evaluate_expert
from rgbs_jax.experts.mujoco_check import evaluate_expert_mujoco
from rgbs_jax.sim import make_env

seeds = [int(s) for s in sys.argv[1].split(",")]
w = len(seeds)
t = time.time()
env = make_env("pick_place", num_worlds=w, image_size=64, tactile=True, render=False)
mjx = {}
res = evaluate_expert(env, w, seed=seeds[0], expert="touch", progress=False)
print(f"MJX: {w} worlds x {env.episode_steps} steps in {time.time() - t:.0f} s", flush=True)
c = evaluate_expert_mujoco("pick_place", w, seed=seeds[0], expert="touch", progress=False)
for i, s in enumerate(res["seeds"]):
    print(f"seed {s}: MJX success {res['successes'][i]} corrections {res['corrections'][i]} "
          f"frames in correction {res['correction_frames'][i]} | MuJoCo C success "
          f"{c['successes'][i]} corrections {c['corrections'][i]} frames "
          f"{c['correction_frames'][i]}")
print(f"MJX {sum(res['successes'])}/{w}, MuJoCo C {sum(c['successes'])}/{w}")
