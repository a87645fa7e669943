"""MuJoCo C physics for the env's worlds on the host, called from jitted code (`EnvConfig.physics`).

On a CPU, MuJoCo Warp runs every kernel as a serial loop; MuJoCo C steps the same model much
faster (measured: docs/findings.md, "Presets and constants"). With `physics="mujoco"` the env's control step hands
the physics to `CPhysics.step`, a `jax.pure_callback` that steps every world of the batch with
`mujoco.mj_step` and writes the result back into the world's MJX (Warp) `Data`: the state
(`STATE_FIELDS`) and what the rest of the step reads from it (`KINEMATIC_FIELDS`: the poses the
renderer, the tactile simulation and the task's success test use). Rendering, touch, saliency and
`EnvState` are the same code on either backend.

The callback is stateless: every call loads each world's full physics state (qpos, qvel, the
solver's warm start, ctrl, mocap poses, time) from its arguments into scratch `MjData` and reads it
back, so a rollout is a pure function of its input state, as with Warp. Everything crosses the
callback in float32 (the MJX data's dtype); inside, MuJoCo C integrates in float64.

Per world the callback also returns status bits (`STATUS_*`), which the env turns into its own:
  STATUS_SOLVER_LIMIT  a physics step's constraint solver ran `opt.iterations` iterations (MuJoCo
                       C's `solver_niter`, per island) or a line search ran `opt.ls_iterations`
                       evaluations: approximate, not an error (`EnvState.solver_limited`).
  STATUS_OVERFLOW      MuJoCo C has no fixed contact / constraint buffer: contacts and constraint
                       rows are allocated in the MjData arena (`<size memory=...>`, 14 MiB for these
                       models), and only when the arena is full does MuJoCo drop them
                       (mjWARN_CONTACTFULL / mjWARN_CNSTRFULL) or stops the step (its stack ran out,
                       `mujoco.FatalError`: that world keeps the state of its last whole substep).
                       That is what `ERROR_PHYSICS_OVERFLOW` means on this backend; Warp's
                       `contacts_per_world` / `njmax` do not apply.
  STATUS_BAD_STATE     MuJoCo C found a non-finite qpos / qvel / qacc (mjWARN_BADQPOS/BADQVEL/
                       BADQACC). Its automatic reset to qpos0 is disabled, so the NaN stays in the
                       state as with Warp (`ERROR_NONFINITE_STATE`).

Why a Python loop over worlds and not `mujoco.rollout`: the solver limit needs each physics step's
iteration count, which `mujoco.rollout` does not return; and on the 2-core development CPU a
threaded `rollout` was not faster than this loop (`mj_step` holds Python's lock, so Python threads
give nothing either); the physics is then a small part of a rendered control step (both measured
in docs/findings.md, "Presets and constants").
The callback is neither differentiable nor shardable by XLA (under `shard_map` each shard calls it
with its own worlds); nothing here needs either.
"""

from __future__ import annotations

import threading

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

PHYSICS_BACKENDS = ("warp", "mujoco")

STATUS_SOLVER_LIMIT = 1
STATUS_OVERFLOW = 2
STATUS_BAD_STATE = 4

# The physics state carried between control steps, loaded into MjData at every call.
STATE_FIELDS = ("qpos", "qvel", "act", "qacc_warmstart", "ctrl", "mocap_pos", "mocap_quat", "time")
# Read back after stepping (with the state fields that change): everything the env's observation
# (render: geom/cam/light poses; touch: xpos, xmat, cvel, subtree_com; success: qpos, xpos) and
# callers of `state.data` read. After `mj_step` these are MuJoCo's values of the last substep's
# forward pass, exactly as after `mjx.step` with Warp.
KINEMATIC_FIELDS = (
    "xpos",
    "xquat",
    "xmat",
    "xipos",
    "ximat",
    "geom_xpos",
    "geom_xmat",
    "site_xpos",
    "site_xmat",
    "cam_xpos",
    "cam_xmat",
    "subtree_com",
    "cvel",
    "cdof",
    "qacc",
)
IMPL_FIELDS = ("light_xpos", "light_xdir")  # MJX keeps these in `Data._impl` (the renderer's)
_OUT_STATE = ("qpos", "qvel", "act", "qacc_warmstart", "time")
_BAD_STATE_WARNINGS = (
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQACC),
)
_FULL_WARNINGS = (int(mujoco.mjtWarning.mjWARN_CONTACTFULL), int(mujoco.mjtWarning.mjWARN_CNSTRFULL))


def default_physics() -> str:
    """The backend an env gets when none is named: "mujoco" on a CPU, "warp" on a GPU."""
    return "mujoco" if jax.default_backend() == "cpu" else "warp"


def check_physics(physics, field: str = "physics") -> str:
    if physics not in PHYSICS_BACKENDS:
        raise ValueError(f"{field} must be one of {list(PHYSICS_BACKENDS)}, got {physics!r}")
    return physics


class CPhysics:
    """Steps a batch of worlds' MJX data with MuJoCo C on the host (see the module docstring).

    Args:
      mj_model: the env's `MjModel` (timestep and solver options as the env set them). A copy is
        kept, with MuJoCo's automatic reset on a bad state turned off.
    """

    def __init__(self, mj_model: mujoco.MjModel):
        self.mj_model = _copy_model(mj_model)
        self.mj_model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        d = mujoco.MjData(self.mj_model)
        self._shapes = {n: (np.shape(getattr(d, n)) if n != "time" else ()) for n in STATE_FIELDS}
        self._out_names = _OUT_STATE + KINEMATIC_FIELDS + IMPL_FIELDS
        # Scratch MjData, one list per concurrent call (shards may call at once). Not thread-local:
        # XLA runs callbacks on its worker threads under short-lived Python thread states, whose
        # thread-local storage (and MjData in it) is freed at the end of each call, which crashed.
        self._free: list[list] = []
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ host side
    def _acquire(self, n: int) -> list:
        with self._lock:
            pool = self._free.pop() if self._free else []
        while len(pool) < n:
            pool.append(mujoco.MjData(self.mj_model))
        return pool

    def _release(self, pool: list) -> None:
        with self._lock:
            self._free.append(pool)

    def host_step(self, nsteps: int, in_names, out_names, out_shapes: dict, *arrays):
        """Numpy in, numpy out: the worlds' state fields `in_names` (of `STATE_FIELDS`, leading
        batch dims alike) after `nsteps` physics steps (0: `mj_forward` only), as the fields
        `out_names` (one world's shape in MJX's layout: `out_shapes`) and an int32 status per world."""
        inputs = dict(zip(in_names, arrays))
        batch = np.shape(inputs["time"])
        n = int(np.prod(batch, dtype=np.int64))
        flat = {k: np.asarray(v, np.float64).reshape((n,) + self._shapes[k]) for k, v in inputs.items()}
        out = {k: np.empty((n,) + tuple(out_shapes[k]), np.float32) for k in out_names}
        status = np.zeros((n,), np.int32)
        pool = self._acquire(n)
        try:
            self._step_worlds(pool[:n], nsteps, in_names, out_names, out_shapes, flat, out, status)
        finally:
            self._release(pool)
        return tuple(out[k].reshape(batch + tuple(out_shapes[k])) for k in out_names) + (status.reshape(batch),)

    def _step_worlds(self, datas, nsteps, in_names, out_names, out_shapes, flat, out, status):
        m = self.mj_model
        iterations, ls_iterations = m.opt.iterations, m.opt.ls_iterations
        for w, d in enumerate(datas):
            for k in in_names:
                if k == "time":
                    d.time = flat[k][w]
                else:
                    getattr(d, k)[:] = flat[k][w]
            d.warning.number[:] = 0
            limited = full = False
            try:
                if nsteps == 0:
                    mujoco.mj_forward(m, d)
                for _ in range(nsteps):
                    mujoco.mj_step(m, d)
                    if not limited:
                        limited = _solver_limited(d, iterations, ls_iterations)
            except mujoco.FatalError:  # the arena's stack ran out mid-step: this world only
                full = True
            warnings = d.warning.number
            full = full or any(warnings[i] for i in _FULL_WARNINGS)
            status[w] = (
                (STATUS_SOLVER_LIMIT if limited else 0)
                | (STATUS_OVERFLOW if full else 0)
                | (STATUS_BAD_STATE if any(warnings[i] for i in _BAD_STATE_WARNINGS) else 0)
            )
            for k in out_names:
                if k == "time":
                    out[k][w] = d.time
                else:
                    out[k][w] = getattr(d, k).reshape(out_shapes[k])  # C's xmat is (n, 9)

    # ------------------------------------------------------------------ JAX side
    def step(self, d, nsteps: int):
        """(MJX data after `nsteps` MuJoCo C physics steps, () int32 status) of one world's data
        (vmappable: a vmapped call steps the whole batch in one callback). `nsteps=0` is
        `mj_forward`: the data's kinematics made consistent with its state."""

        def field(k):
            return getattr(d._impl, k) if k in IMPL_FIELDS else getattr(d, k)

        # Empty fields (act, mocap of a model without them) do not cross the callback: an empty
        # buffer that is both a callback operand and passed through segfaulted XLA's CPU runtime.
        ins = tuple(k for k in STATE_FIELDS if field(k).size or k == "time")
        outs = tuple(k for k in self._out_names if field(k).size or k == "time")
        shapes = {k: field(k).shape for k in outs}
        result_shape = tuple(jax.ShapeDtypeStruct(shapes[k], jnp.float32) for k in outs) + (
            jax.ShapeDtypeStruct((), jnp.int32),
        )
        args = tuple(jnp.asarray(field(k), jnp.float32) for k in ins)

        def host(*arrays):
            return self.host_step(nsteps, ins, outs, shapes, *arrays)

        *values, status = jax.pure_callback(host, result_shape, *args, vmap_method="broadcast_all")
        values = {k: v.astype(field(k).dtype) for k, v in zip(outs, values)}
        d = d.replace(**{k: v for k, v in values.items() if k not in IMPL_FIELDS})
        impl = {k: v for k, v in values.items() if k in IMPL_FIELDS}
        if impl:
            d = d.replace(_impl=d._impl.replace(**impl))
        return d, status


def _solver_limited(d: mujoco.MjData, iterations: int, ls_iterations: int) -> bool:
    """The last `mj_step` stopped some island's solver (or a line search) at its iteration limit."""
    islands = max(1, int(d.nisland))
    niter = d.solver_niter[:islands]
    if np.any(niter >= iterations):
        return True
    neval = d.solver.neval
    for i, k in enumerate(niter):
        if k and np.any(neval[i * mujoco.mjNSOLVER : i * mujoco.mjNSOLVER + k] >= ls_iterations):
            return True
    return False


def _copy_model(mj_model: mujoco.MjModel) -> mujoco.MjModel:
    import copy  # pylint: disable=import-outside-toplevel

    return copy.copy(mj_model)
