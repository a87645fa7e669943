import time, sys
sys.path.insert(0, "tests/train")
import jax, numpy as np
from rgbs_train_testutil import tiny_cfg, write_dataset
from rgbs_jax import train as T
t=time.perf_counter()
def lap(m):
    global t
    n=time.perf_counter(); print(f"{m}: {n-t:.1f}s", flush=True); t=n
ds=str(write_dataset(__import__("pathlib").Path("/tmp/s17/ds_prof.zarr")))
lap("dataset")
cfg=tiny_cfg("/tmp/s17/prof_runs", ds, "train.steps=6", "train.save_every=2", "train.keep=5", name="s")
_, normalizer, dd = T.load_data(cfg, ds); mesh=T.make_mesh(None)
dd, normalizer = T.replicate(dd, mesh), T.replicate(normalizer, mesh)
lap("load")
seeds=[3,7]
policy, stacked, seeds_step = T._build(T.seed_configs(cfg, seeds)[0], dd, normalizer, mesh, seeds)
stacked = T.replicate(stacked, mesh); lap("build seeds")
_, tx = T.init_train_state(cfg, policy, dd, normalizer, jax.random.PRNGKey(0)); lap("init 1")
one_step = jax.jit(T.make_train_step(cfg, policy, tx))
singles = [T.init_train_state(cfg, policy, dd, normalizer, jax.random.PRNGKey(s))[0] for s in seeds]; lap("init 2")
stacked, m = seeds_step(stacked, dd, normalizer); jax.block_until_ready(m); lap("seeds step 1")
stacked, m = seeds_step(stacked, dd, normalizer); jax.block_until_ready(m); lap("seeds step 2")
stacked, m = seeds_step(stacked, dd, normalizer); jax.block_until_ready(m); lap("seeds step 3")
print(seeds_step._cache_size() if hasattr(seeds_step, "_cache_size") else "")
o = one_step(singles[0], dd, normalizer); jax.block_until_ready(o); lap("one step 1")
o = one_step(singles[1], dd, normalizer); jax.block_until_ready(o); lap("one step 2")
