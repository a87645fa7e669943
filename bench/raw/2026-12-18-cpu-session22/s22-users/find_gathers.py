"""Lists the gather / dynamic_slice / scatter primitives in the ONNX-exported function's jaxpr."""
import sys, collections
sys.path.insert(0, "tests/runtime")
import jax, numpy as np
import conftest as C
src = open("tests/runtime/conftest.py").read()
ns = {}
body = src[src.index("def _build"):src.index("    path = str(tmp_dir")]
exec("from __future__ import annotations\nimport jax, jax.numpy as jnp, numpy as np, types\n" + body + "    return locals()\n", ns)
v = ns["_build"](None)
from rgbs_jax import export as ex
from rgbs_jax.data.augment import AugmentConfig
from rgbs_jax.policy import Policy
from rgbs_jax.onnx_export import _loop_free_saliency, OBS_INPUTS
pc = v["pc"]; policy = Policy(pc)
sal = ex.saliency_variants(v["saliency"], 6.0)["constant"]
w = ex.flatten_variables(v["variables"]); norm = ex.normalizer_arrays(v["normalizer"])
_, _, obs_spec, key_spec = ex.input_specs(pc, w, norm, num_cameras=2, image_size=C.RENDER_SIZE)
noise_spec = jax.eval_shape(ex.make_noise_fn(policy), key_spec)
fn = ex.make_noise_inference_fn(policy, chain=v["chain"], saliency_config=sal, image_size=C.RENDER_SIZE,
                                augment=AugmentConfig(**C.CROP))
with _loop_free_saliency():
    closed = jax.make_jaxpr(lambda o, n: fn(w, norm, o, n))(obs_spec, noise_spec)
from jax.extend.core import jaxprs_in_params
hits = collections.Counter()
def walk(j):
    for e in j.eqns:
        if e.primitive.name in ("gather", "dynamic_slice", "scatter", "scatter-add", "dynamic_update_slice", "while", "scan"):
            tb = e.source_info.traceback
            frames = [f"{f.file_name.split('/work/')[-1]}:{f.line_num}" for f in tb.frames if "rgbs_jax" in f.file_name][:3] if tb else []
            hits[(e.primitive.name, str([x.aval.str_short() for x in e.invars][:2]), tuple(frames))] += 1
        for sub in jaxprs_in_params(e.params):
            walk(sub)
walk(closed.jaxpr)
for k, n in hits.items(): print(n, k)
