"""Trace every MuJoCo C callback of the test's eval_shard rollouts (1 vs 4 CPU devices).

    XLA_FLAGS=--xla_force_host_platform_device_count=4 JAX_PLATFORMS=cpu PYTHONPATH=$PWD:tests/train \
        python probe_trace.py /tmp/s21/shard     -> /tmp/s21/shard/trace.pkl
"""
import pickle
import sys

import jax
import numpy as np
from rgbs_train_testutil import make_checkpoint, tiny_cfg, write_dataset

from envs.tasks import get_task
from rgbs_jax import checkpoint as ckpt
from rgbs_jax import evaluate as E
from rgbs_jax.policy import Policy
from rgbs_jax.sim import cphysics, make_env

tmp = sys.argv[1]
TAG, LOG = [None], []
orig = cphysics.CPhysics.host_step


def host_step(self, nsteps, in_names, out_names, out_shapes, *arrays):
    res = orig(self, nsteps, in_names, out_names, out_shapes, *arrays)
    LOG.append((TAG[0], nsteps, in_names, out_names, dict(out_shapes),
                [np.array(a) for a in arrays], [np.array(r) for r in res]))
    return res


cphysics.CPhysics.host_step = host_step
ds = write_dataset(f"{tmp}/demos.zarr")
devs = jax.devices()
cfg = tiny_cfg(tmp, ds, head="bc_mlp", name="evshard")
lp = ckpt.load_policy(make_checkpoint(cfg, ds))
init = np.asarray(get_task("pick_place").eval_states[:4], np.float32)
occl = np.array([False, True, False, True])
outs = {}
for n in (1, 4):
    TAG[0] = n
    env = make_env("pick_place", num_worlds=4, image_size=cfg.data.image_size, render=False, devices=devs[:n])
    run = E.make_rollout(env, Policy(lp.policy_config), cfg, lp.normalizer, 6, record_worlds=(0, 2),
                         video_every=2)
    outs[n] = jax.device_get(run(lp.variables, init, occl, jax.random.PRNGKey(0)))
    print(n, "done", flush=True)
with open(f"{tmp}/trace.pkl", "wb") as f:
    pickle.dump({"outs": outs, "log": LOG, "substeps": env.config.substeps}, f)
a, b = outs[1], outs[4]
for k in ("final_qpos", "first_chunk", "saliency"):
    print(k, float(np.max(np.abs(np.asarray(a[k], np.float64) - np.asarray(b[k], np.float64)))))
