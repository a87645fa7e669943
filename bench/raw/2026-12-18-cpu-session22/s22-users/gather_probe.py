"""Does jax2onnx 0.17.1 convert the FK's node gather (x[:, idx], as in kinematics.py:172) correctly?"""
import numpy as np, jax, jax.numpy as jnp, jax2onnx, onnxruntime as ort
idx = np.random.default_rng(0).integers(0, 26, 44).astype(np.int32)
def f(x, r):
    return x[:, idx], r[:, idx]
xs = jax.ShapeDtypeStruct((2, 26, 3), jnp.float32); rs = jax.ShapeDtypeStruct((2, 26, 3, 3), jnp.float32)
print(jax.make_jaxpr(f)(xs, rs))
m = jax2onnx.to_onnx(f, [xs, rs], model_name="g")
s = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
x = np.random.default_rng(1).normal(size=(2, 26, 3)).astype(np.float32); r = np.random.default_rng(2).normal(size=(2, 26, 3, 3)).astype(np.float32)
outs = s.run(None, {s.get_inputs()[0].name: x, s.get_inputs()[1].name: r})
print("max err", [float(np.abs(o - w).max()) for o, w in zip(outs, f(x, r))], [o.shape for o in outs])
