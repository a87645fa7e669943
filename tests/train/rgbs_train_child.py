"""Subprocess driver of the sharding and SIGKILL tests (run as a script).

    python rgbs_train_child.py shard  <tmp> <dataset>            -> prints max |EMA(1 dev) - EMA(4 dev)|
    python rgbs_train_child.py train  <tmp> <dataset> <name> <steps> <save_every>
"""

import json
import sys

import jax
import numpy as np
from rgbs_train_testutil import tiny_cfg

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import train as T


def main():
    mode, tmp, dataset = sys.argv[1:4]
    if mode == "shard":
        devs = jax.devices()
        assert len(devs) == 4, devs
        out = {}
        for n in (1, 4):
            cfg = tiny_cfg(tmp, dataset, "train.steps=3", f"name=dev{n}", "train.batch_size=8")
            r = T.train(cfg, run_eval=False, export=False, progress=False, devices=devs[:n])
            out[n] = ckpt.load_policy(cfg.run_dir).variables
            out[f"loss{n}"] = r["loss"]
        a, b = (jax.tree_util.tree_leaves(out[n]) for n in (1, 4))
        diff = max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in zip(a, b))
        scale = max(float(np.max(np.abs(np.asarray(x)))) for x in a)
        print(json.dumps({"max_abs_diff": diff, "scale": scale, "loss1": out["loss1"], "loss4": out["loss4"]}))
    elif mode == "train":
        name, steps, save_every = sys.argv[4], int(sys.argv[5]), int(sys.argv[6])
        cfg = tiny_cfg(tmp, dataset, f"train.steps={steps}", f"train.save_every={save_every}", "train.keep=2",
                       name=name)
        r = T.train(cfg, run_eval=False, export=False, progress=False)
        print(json.dumps({"step": r["step"]}))
    else:
        raise SystemExit(f"unknown mode {mode!r}")


if __name__ == "__main__":
    main()
