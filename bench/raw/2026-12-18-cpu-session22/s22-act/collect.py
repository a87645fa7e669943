import time
from rgbs_jax.config import load_config
from rgbs_jax.training.data import ensure_dataset
cfg = load_config("cpu", sets=["data.expert=perfect", "data.collect_steps=300", "runs_dir=/tmp/s22/act"])
print(cfg.dataset_path, cfg.physics, cfg.expert, flush=True)
t = time.time()
print(ensure_dataset(cfg), round(time.time() - t, 1), "s", flush=True)
