"""XLA:CPU float32 geometry products vmapped over 4 worlds vs 1 world per call: same bits per world?"""
import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax import precise

rng = np.random.default_rng(0)
P = 1500
cases = {
    "matmul (P,3)@(3,3)": (lambda p, r: precise.matmul(p, r), (rng.normal(size=(4, P, 3)), rng.normal(size=(4, 3, 3)))),
    "einsum pij,pj": (lambda r, p: precise.einsum("pij,pj->pi", r, p), (rng.normal(size=(4, P, 3, 3)), rng.normal(size=(4, P, 3)))),
    "einsum ij,mj (projection)": (lambda r, p: precise.einsum("ij,mj->mi", r, p), (rng.normal(size=(4, 3, 3)), rng.normal(size=(4, P, 3)))),
    "sum(x*y, -1)": (lambda x, y: jnp.sum(x * y, axis=-1), (rng.normal(size=(4, P, 3)), rng.normal(size=(4, P, 3)))),
    "x0*y0 + x1*y1 + x2*y2": (lambda x, y: x[..., 0] * y[..., 0] + x[..., 1] * y[..., 1] + x[..., 2] * y[..., 2],
                              (rng.normal(size=(4, P, 3)), rng.normal(size=(4, P, 3)))),
    "einsum pj,pj (HIGHEST)": (lambda x, y: precise.einsum("pj,pj->p", x, y), (rng.normal(size=(4, P, 3)), rng.normal(size=(4, P, 3)))),
}
for name, (f, args) in cases.items():
    args = [jnp.asarray(a, jnp.float32) for a in args]
    four = np.asarray(jax.jit(jax.vmap(f))(*args))
    one = np.concatenate([np.asarray(jax.jit(jax.vmap(f))(*[a[w:w + 1] for a in args])) for w in range(4)])
    print(f"{name}: max |4 per call - 1 per call| = {float(np.max(np.abs(four - one))):.3g}")
