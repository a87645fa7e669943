"""MuJoCo Warp's ray-cast renderer on the host's CPU cores, called from jitted code.

On a GPU the env renders through MJX's FFI (`mjx.refit_bvh` + `mjx.render`): one Warp kernel
launch over all worlds x rays, on the device. On a CPU that launch is a serial loop on one core
(Warp has no CPU threading), and it is most of a control step once MuJoCo C does the physics
(`rgbs_jax.sim.cphysics`). `HostRenderer` runs the very same Warp kernels (`mujoco_warp`'s
`refit_bvh` and `render`, with the env's render settings) from a `jax.pure_callback`, with the
worlds split into `threads` chunks, each with its own render context (BVH and image buffers) and
rendered by its own Python thread: Warp's CPU kernels run in C without holding Python's lock, so
the chunks render in parallel on as many cores.

Every ray of every world is cast by the same kernel as on the MJX path, so the images are those
MJX renders (tests/sim/test_crender.py: equal to 1/255 on the same state; only the BVH's tree
differs, one per chunk instead of one for all worlds). The callback takes exactly what the
renderer reads from the data (geom, camera and light poses) and returns the packed uint32 pixels,
unpacked in JAX as `mjx.get_rgb` does. It is neither differentiable nor shardable; nothing here
needs either.
"""

from __future__ import annotations

import concurrent.futures
import os
import threading
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import warp as wp
from mujoco.mjx.third_party import mujoco_warp as mjw

# What the renderer (and its BVH refit) reads from a world's data, as (field, Warp dtype).
POSE_FIELDS = (
    ("geom_xpos", wp.vec3),
    ("geom_xmat", wp.mat33),
    ("cam_xpos", wp.vec3),
    ("cam_xmat", wp.mat33),
    ("light_xpos", wp.vec3),
    ("light_xdir", wp.vec3),
)


RENDERERS = ("mjx", "host")


def default_renderer() -> str:
    """The renderer an env gets when none is named: "host" on a CPU, "mjx" on a GPU."""
    return "host" if jax.default_backend() == "cpu" else "mjx"


def check_renderer(renderer, field: str = "renderer") -> str:
    if renderer not in RENDERERS:
        raise ValueError(f"{field} must be one of {list(RENDERERS)}, got {renderer!r}")
    return renderer


def available_cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def check_render_threads(threads, field: str = "render_threads") -> None:
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"{field} must be a positive int or None (one per CPU core), got {threads!r}")


class HostRenderer:
    """Renders `nworld` worlds' cameras with MuJoCo Warp on the CPU, in `threads` threads.

    Args:
      mj_model: the env's `MjModel`.
      nworld: the most worlds one call renders (a call may render fewer).
      threads: render threads (None: one per available core), at most `nworld`.
      **context_kwargs: `mujoco_warp.create_render_context` settings (cam_res, render_rgb, ...),
        the same as the env gives MJX's context.
    """

    def __init__(self, mj_model: mujoco.MjModel, nworld: int, threads: int | None = None, **context_kwargs):
        check_render_threads(threads)
        self.nworld = int(nworld)
        self.threads = max(1, min(threads or available_cores(), self.nworld))
        self.mj_model = mj_model
        device = wp.get_device("cpu")
        with wp.ScopedDevice(device):
            self._model = mjw.put_model(mj_model)
            sizes = [len(c) for c in np.array_split(np.arange(self.nworld), self.threads)]
            self._chunks = [self._make_chunk(mj_model, n, context_kwargs) for n in sizes]
        rc0 = self._chunks[0][1]
        self.total_pixels = int(rc0.rgb_data.shape[1])
        self.rgb_adr = [int(a) for a in rc0.rgb_adr.numpy()]
        self.cam_res = [tuple(int(v) for v in r) for r in rc0.cam_res.numpy()]
        self._pool = (
            concurrent.futures.ThreadPoolExecutor(self.threads, thread_name_prefix="render")
            if self.threads > 1
            else None
        )
        self._lock = threading.Lock()  # one call at a time: the chunks' buffers are shared state
        self._warm_up()

    @staticmethod
    def _make_chunk(mj_model, n, context_kwargs):
        rc = mjw.create_render_context(mjm=mj_model, nworld=n, **context_kwargs)  # on the scoped CPU
        d = types.SimpleNamespace(nworld=n, flexvert_xpos=wp.zeros((n, mj_model.nflexvert), dtype=wp.vec3))
        d0 = mujoco.MjData(mj_model)
        mujoco.mj_forward(mj_model, d0)
        for name, dtype in POSE_FIELDS:
            one = np.asarray(getattr(d0, name), np.float32).reshape((-1,) + ((3, 3) if dtype is wp.mat33 else (3,)))
            setattr(d, name, wp.array(np.broadcast_to(one, (n,) + one.shape).copy(), dtype=dtype))
        return d, rc

    def _warm_up(self):
        # Warp builds each context's specialised render kernel and loads its modules at the first
        # launch: do it here, one context after the other, not in the render threads at once.
        with wp.ScopedDevice("cpu"):
            for d, rc in self._chunks:
                mjw.refit_bvh(self._model, d, rc)
                mjw.render(self._model, d, rc)

    # ------------------------------------------------------------------ host side
    def _render_chunk(self, chunk: int, poses: dict, lo: int, hi: int, out: np.ndarray) -> None:
        """Renders worlds lo:hi in chunk `chunk`'s context into out[lo:hi]."""
        d, rc = self._chunks[chunk]
        k = hi - lo
        for name, _ in POSE_FIELDS:
            arr = getattr(d, name).numpy()  # a view of the Warp CPU buffer
            arr[:k] = poses[name][lo:hi].reshape((k,) + arr.shape[1:])
        d.nworld = k  # the kernels launch over the first k worlds
        with wp.ScopedDevice("cpu"):  # also on a machine whose default Warp device is a GPU
            mjw.refit_bvh(self._model, d, rc)
            mjw.render(self._model, d, rc)
        out[lo:hi] = rc.rgb_data.numpy()[:k]  # copied out of the context's (reused) buffer

    def host_render(self, *arrays) -> np.ndarray:
        """Numpy in, numpy out: the packed uint32 pixels (batch..., total_pixels) of the worlds
        whose `POSE_FIELDS` are `arrays` (leading batch dims alike)."""
        batch = np.shape(arrays[0])[:-2]
        n = int(np.prod(batch, dtype=np.int64))
        if n > self.nworld:
            raise ValueError(f"HostRenderer sized for {self.nworld} worlds got {n}")
        poses = {
            name: np.asarray(a, np.float32).reshape((n,) + np.shape(a)[len(batch) :])
            for (name, _), a in zip(POSE_FIELDS, arrays)
        }
        # n worlds over the chunks as evenly as they split nworld (so each fits its chunk)
        counts = [len(c) for c in np.array_split(np.arange(n), self.threads)]
        bounds = np.concatenate([[0], np.cumsum(counts)]).astype(int)
        jobs = [(c, int(bounds[c]), int(bounds[c + 1])) for c in range(self.threads) if counts[c]]
        out = np.empty((n, self.total_pixels), np.uint32)
        with self._lock:  # every chunk's pixels are in `out` before another call may reuse them
            if self._pool is None or len(jobs) == 1:
                for c, lo, hi in jobs:
                    self._render_chunk(c, poses, lo, hi, out)
            else:
                list(self._pool.map(lambda j: self._render_chunk(j[0], poses, j[1], j[2], out), jobs))
        return out.reshape(batch + (self.total_pixels,))

    # ------------------------------------------------------------------ JAX side
    def render(self, d) -> jax.Array:
        """(ncam, H, W, 3) float32 RGB in [0, 1] of one world's MJX data (vmappable: a vmapped
        call renders the whole batch in one callback)."""
        args = tuple(jnp.asarray(a, jnp.float32) for a in pose_arrays(d))
        packed = jax.pure_callback(
            self.host_render, jax.ShapeDtypeStruct((self.total_pixels,), jnp.uint32), *args, vmap_method="broadcast_all"
        )
        return jnp.stack([unpack_rgb(packed, adr, res) for adr, res in zip(self.rgb_adr, self.cam_res)])


def pose_arrays(d) -> tuple:
    """MJX data's `POSE_FIELDS`, in that order (MJX keeps the lights' in `Data._impl`)."""
    return tuple(getattr(d._impl, k) if k.startswith("light_") else getattr(d, k) for k, _ in POSE_FIELDS)


def unpack_rgb(packed: jax.Array, adr: int, res: tuple[int, int]) -> jax.Array:
    """One camera's (..., H, W, 3) float32 RGB from packed ABGR uint32 pixels (`mjx.get_rgb`)."""
    width, height = res
    px = jax.lax.dynamic_slice_in_dim(packed, adr, width * height, axis=packed.ndim - 1)
    b = (px & 0xFF).astype(jnp.float32) / 255.0
    g = ((px >> 8) & 0xFF).astype(jnp.float32) / 255.0
    r = ((px >> 16) & 0xFF).astype(jnp.float32) / 255.0
    return jnp.stack([r, g, b], axis=-1).reshape(px.shape[:-1] + (height, width, 3))
