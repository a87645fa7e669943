import time, sys
sys.path.insert(0, "tests/train")
import jax
from rgbs_train_testutil import tiny_cfg, write_dataset
from rgbs_jax import train as T
from rgbs_jax.policy import Policy
import pathlib, shutil
shutil.rmtree("/tmp/s17/ds_p2.zarr", ignore_errors=True)
ds=str(write_dataset(pathlib.Path("/tmp/s17/ds_p2.zarr")))
cfg=tiny_cfg("/tmp/s17/prof_runs", ds, name="s")
_, normalizer, dd = T.load_data(cfg, ds)
policy=Policy(cfg.policy_config)
for i in range(2):
    t=time.perf_counter(); b=T.example_batch(cfg, dd, normalizer); jax.block_until_ready(b); t1=time.perf_counter()
    v=policy.init(jax.random.PRNGKey(i), b["obs"]); jax.block_until_ready(v); t2=time.perf_counter()
    st,tx=T.init_train_state(cfg, policy, dd, normalizer, jax.random.PRNGKey(i), b); jax.block_until_ready(st); t3=time.perf_counter()
    print(f"example_batch {t1-t:.1f}  policy.init {t2-t1:.1f}  init_train_state(batch given) {t3-t2:.1f}", flush=True)
