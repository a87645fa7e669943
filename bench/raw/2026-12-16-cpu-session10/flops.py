"""FLOPs per training step of the paper config (XLA cost analysis of the step lowered for the CPU)."""
import sys, tempfile, json
import jax
from rgbs_jax.bench import train as B
from rgbs_jax import train as T
out = {}
with tempfile.TemporaryDirectory() as tmp:
    for dtype, sets in (("float32", []), ("bfloat16", []), ("bfloat16", ["policy.head_config.conv1d=patches"])):
        cfg, ds = B._bench_config("paper", tmp, dtype, sets)
        _, normalizer, dd = T.load_data(cfg, ds)
        mesh = T.make_mesh(None)
        policy, init_host, step_fn = T._build(cfg, dd, normalizer, mesh)
        fl = B.step_flops(step_fn, init_host, dd, normalizer)
        key = dtype + ("+patches" if sets else "")
        out[key] = fl
        print(key, fl / 1e12 if fl else None, "TFLOP per step", flush=True)
json.dump(out, open("/tmp/flops.json", "w"))
