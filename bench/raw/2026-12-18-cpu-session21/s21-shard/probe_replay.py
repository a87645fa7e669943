"""Open loop: the 1-device rollout's first actions (first_chunk, from trace.pkl) held for 6 steps on
the 1- and 4-device envs: physics, touch and saliency bit for bit? Does the hand touch anything?"""
import pickle
import sys

import jax
import jax.numpy as jnp
import numpy as np

from envs.tasks import get_task
from rgbs_jax.sim import make_env

tr = pickle.load(open(sys.argv[1], "rb"))
act = jnp.asarray(tr["outs"][1]["first_chunk"][:, 0])
init = np.asarray(get_task("pick_place").eval_states[:4], np.float32)
occl = np.array([False, True, False, True])
devs = jax.devices()
res = {}
for n in (1, 4):
    env = make_env("pick_place", num_worlds=4, image_size=48, render=False, devices=devs[:n])
    s0 = env.batch_reset_to(init, occl)
    step = jax.jit(env.batch_step)
    recs = []
    for t in range(6):
        s0 = step(s0, act)
        recs.append(jax.device_get((s0.data.qpos, s0.obs["saliency"], s0.obs["tactile"])))
    res[n] = [np.stack(r) for r in zip(*recs)]
for k, x, y in zip(("qpos", "saliency", "tactile"), res[1], res[4]):
    print(k, x.shape, "|1-4| max", float(np.max(np.abs(x.astype(np.float64) - y))), "max |value|",
          float(np.max(np.abs(x))), "per step max", [float(np.max(np.abs(v))) for v in x])
