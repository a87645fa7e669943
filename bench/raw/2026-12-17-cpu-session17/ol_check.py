import csv, jax
from rgbs_jax import checkpoint as ckpt, train as T
run = "/tmp/fresh_runs/pick_place_dp_rgbs_lr3e-4_cpu_seed1"
loaded = ckpt.load_policy(run); cfg = loaded.config
ds, normalizer, dd = T.load_data(cfg, cfg.dataset_path, loaded.normalizer)
heldout = T.heldout_dataset(cfg, ds)
ol = T.OpenLoop(cfg, dd, heldout, normalizer, T.make_mesh(None))(loaded.variables)
row = [r for r in csv.DictReader(open(run + "/metrics.csv")) if r.get("val/open_loop_mae_train")][-1]
for k in sorted(ol):
    print(k, ol[k], row.get(k))
