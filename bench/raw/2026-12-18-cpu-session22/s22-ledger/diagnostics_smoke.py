import sys, os
sys.path.insert(0, "tests/train")
from rgbs_train_testutil import tiny_cfg, write_dataset
from rgbs_jax import train as T
from rgbs_jax import diagnostics as D
tmp = "/tmp/s22/ledger/diag"
ds = os.path.join(tmp, "ds.zarr")
if not os.path.exists(ds):
    write_dataset(ds, image_size=48, episodes=3)
cfg = tiny_cfg(tmp, ds, "train.open_loop_every=0", "data.val_episodes=1", "train.eval_every=0", name="diag")
import dataclasses
T.train(cfg, run_eval=False, export=False, progress=False)
res = D.run_diagnostics(cfg.run_dir, windows=16, batch=8)
print(D.format_report(res))
print(res["splits"]["train"]["encoder"])
