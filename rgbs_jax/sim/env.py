"""The batched simulated world: pure `reset` / `step` on one world's pytree state.

Rendering runs MuJoCo Warp's ray-cast renderer, through MJX's FFI (`EnvConfig.renderer="mjx"`, the
GPU's default) or from a host callback over the CPU's cores (`"host"`, the CPU's default,
`rgbs_jax.sim.crender`; the same kernels and images); the physics on MuJoCo Warp too
(`EnvConfig.physics="warp"`, the GPU's default) or on MuJoCo C on the host through a callback
(`"mujoco"`, the CPU's default, `rgbs_jax.sim.cphysics`): the state stays an MJX `Data` either way.

`reset(rng)` and `step(state, action)` are written for ONE world and are meant to be batched as
`jax.jit(jax.vmap(env.step))` over exactly `num_worlds` worlds: the batch renderer's buffers are
sized for that many worlds (Warp allocates them outside JAX). Roll out as `lax.scan` over time of
the vmapped step (`rollout`), not `vmap` of a scan: `mjx.render` misbehaves under
`jax.vmap(jax.lax.scan(...))`.

Several devices (`make_env(..., devices=[...])`): the worlds are split into equal shards, one per
device, along the mesh axis `SHARD_AXIS`. Each device simulates and renders its own shard (MuJoCo
Warp's FFI calls cannot be partitioned by XLA's SPMD partitioner, so the batched functions are
`jax.shard_map`s over that axis: `env.shard_map`, `env.batch_*`, `rollout`). Inside a shard the
one-world functions are vmapped over `worlds_per_shard` worlds. The render context holds one
renderer per GPU (MJX's `create_render_context(devices=...)`); each shard's call uses its GPU's.
Rendering sharded over host CPU devices is refused: Warp has one CPU device, so MJX's shards would
share one renderer's buffers (outside JAX) and race (the host renderer, `renderer="host"`, already
spreads one batch over the cores); physics and touch shard there as on GPUs.

Observations (`state.obs`):
  proprio   (22,)        joint positions (rad) in `envs.robot.constants.JOINT_NAMES` order
  rgb       (2, H, W, 3) float32 in [0, 1], cameras in `CAMERA_NAMES` order (front, side)
  tactile   (44,)        tactile node readings (N) in `TACTILE_NODE_NAMES` order
  saliency  (2, H, W)    float32 in [0, 1], the RGB-S saliency map of each camera
Actions: (22,) float32 joint position targets (rad), same order, clipped to the joint ranges.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P
from mujoco import mjx

from envs.robot import constants as rc
from envs.tasks import OCCLUSION_FRACTION, TaskSpec, get_task
from rgbs_jax.saliency.camera import CameraParams, mujoco_camera_params
from rgbs_jax.saliency.projection import project_points
from rgbs_jax.sim import cphysics, crender
from rgbs_jax.sim import model as model_lib

CONTROL_HZ = rc.CONTROL_HZ
SHARD_AXIS = "worlds"  # the mesh axis the worlds of a sharded env are split along
MIN_IMAGE_SIZE = 16
MAX_IMAGE_SIZE = 640

# Bits of `EnvState.error`.
ERROR_NONFINITE_ACTION = 1
ERROR_PHYSICS_OVERFLOW = 2
ERROR_NONFINITE_STATE = 4

# When a world's occlusion rectangles black out its images (`reset_to(init, occlusion)`; the
# evaluation conditions "normal", "occluded", "occluded_after_touch" of `rgbs_jax.config.CONDITIONS`):
# never, from the first frame, or from the first frame in which any tactile node reads a force
# (then until the episode ends). The paper's real-world protocol attaches the mask "after the
# highlighted interaction stage"; OCCLUDE_AFTER_TOUCH is that protocol in simulation: the policy
# sees the object during the reach and loses it once the hand touches it.
OCCLUDE_NEVER, OCCLUDE_FROM_START, OCCLUDE_AFTER_TOUCH = 0, 1, 2
OCCLUSIONS = (OCCLUDE_NEVER, OCCLUDE_FROM_START, OCCLUDE_AFTER_TOUCH)

# MuJoCo Warp's per-world `overflow` bitmask (`mujoco_warp.OverflowType`). Two of its bits are not
# overflows: the constraint solver or its line search stopped at the iteration limit. That step is
# approximate (as in MuJoCo C, which warns and goes on), nothing was dropped, so it is reported as
# `EnvState.solver_limited`, not as an error; every other bit means a buffer was too small.
try:
    from mujoco.mjx.third_party.mujoco_warp import OverflowType as _OverflowType

    SOLVER_LIMIT_BITS = int(_OverflowType.ITERATIONS | _OverflowType.LS_ITERATIONS)
except (ImportError, AttributeError):  # the layout of mujoco-mjx 3.17
    SOLVER_LIMIT_BITS = (1 << 9) | (1 << 10)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static settings of an env (everything here is fixed for a compiled rollout).

    Attributes:
      task: task name (see `envs.tasks.TASKS`).
      num_worlds: worlds simulated (and rendered) together.
      image_size: side of the square camera images (pixels), 16..640.
      render: render RGB (False gives black images, for fast physics-only rollouts).
      physics_dt: MuJoCo timestep (s); `round(1 / (CONTROL_HZ * physics_dt))` substeps per step.
      njmax: constraint rows per world.
      contacts_per_world: MuJoCo contacts per world (None: the task's budget).
      episode_steps: episode length in control steps (None: the task's).
      solver_iterations: the constraint solver's iteration limit (None: the model's,
        `opt.iterations` = 100); a step that reaches it sets `EnvState.solver_limited`.
      physics: who steps the physics: "warp" (MuJoCo Warp, on the device, vmapped) or "mujoco"
        (MuJoCo C on the host through a callback, `rgbs_jax.sim.cphysics`; rendering, touch and
        the state stay MJX's). None: "mujoco" on a CPU backend, "warp" on a GPU
        (`cphysics.default_physics`); the config always holds the resolved name.
      renderer: who runs MuJoCo Warp's ray-cast renderer: "mjx" (MJX's FFI, one kernel launch over
        all worlds on the device) or "host" (the same kernels on the host's CPU cores from a
        callback, the worlds split over `render_threads` threads, `rgbs_jax.sim.crender`; the same
        images). None: "host" on a CPU backend, "mjx" on a GPU; the config holds the resolved name.
      render_threads: threads of the "host" renderer (None: one per available CPU core).
    """

    task: str = "pick_place"
    num_worlds: int = 1
    image_size: int = rc.IMAGE_SIZE
    render: bool = True
    physics_dt: float = 0.002
    njmax: int = 400
    contacts_per_world: int | None = None
    episode_steps: int | None = None
    solver_iterations: int | None = None
    physics: str | None = None
    renderer: str | None = None
    render_threads: int | None = None

    def __post_init__(self):
        get_task(self.task)
        if self.physics is None:
            object.__setattr__(self, "physics", cphysics.default_physics())
        cphysics.check_physics(self.physics, "physics")
        if self.renderer is None:
            object.__setattr__(self, "renderer", crender.default_renderer())
        crender.check_renderer(self.renderer, "renderer")
        crender.check_render_threads(self.render_threads, "render_threads")
        if isinstance(self.num_worlds, bool) or not isinstance(self.num_worlds, int) or self.num_worlds < 1:
            raise ValueError(f"num_worlds must be a positive int, got {self.num_worlds!r}")
        if (
            isinstance(self.image_size, bool)
            or not isinstance(self.image_size, int)
            or not MIN_IMAGE_SIZE <= self.image_size <= MAX_IMAGE_SIZE
        ):
            raise ValueError(
                f"image_size must be an int in [{MIN_IMAGE_SIZE}, {MAX_IMAGE_SIZE}], got {self.image_size!r}"
            )
        if not 0.0 < self.physics_dt <= 0.01:
            raise ValueError(f"physics_dt must be in (0, 0.01] s, got {self.physics_dt!r}")
        substeps = 1.0 / (CONTROL_HZ * self.physics_dt)
        if abs(substeps - round(substeps)) > 1e-6:
            raise ValueError(
                f"physics_dt={self.physics_dt!r} must divide the control period "
                f"1/{CONTROL_HZ:g} s into a whole number of substeps"
            )
        if self.njmax < 1:
            raise ValueError(f"njmax must be positive, got {self.njmax!r}")
        if self.contacts_per_world is not None and self.contacts_per_world < 1:
            raise ValueError(f"contacts_per_world must be positive, got {self.contacts_per_world!r}")
        if self.episode_steps is not None and self.episode_steps < 1:
            raise ValueError(f"episode_steps must be positive, got {self.episode_steps!r}")
        if self.solver_iterations is not None and (
            isinstance(self.solver_iterations, bool)
            or not isinstance(self.solver_iterations, int)
            or self.solver_iterations < 1
        ):
            raise ValueError(f"solver_iterations must be a positive int, got {self.solver_iterations!r}")

    @property
    def substeps(self) -> int:
        return int(round(1.0 / (CONTROL_HZ * self.physics_dt)))


@struct.dataclass
class EnvState:
    """One world's state (a pytree; batched along a leading axis under vmap).

    Attributes:
      data: MJX (Warp) `Data`.
      obs: observation dict (see the module docstring).
      contacts: dense tactile contacts of this step (`rgbs_jax.tactile.DenseContacts`).
      init: (2,) the object's initial (x, y) of this episode.
      occlusion: when this world's cameras get occluded: OCCLUDE_NEVER, OCCLUDE_FROM_START or
        OCCLUDE_AFTER_TOUCH (int32; evaluation's conditions).
      occluded: the occlusion rectangles black out this step's images (from the first frame for
        OCCLUDE_FROM_START; latched at the first touch for OCCLUDE_AFTER_TOUCH).
      step: control steps taken.
      success: the task's success test on the current state.
      ever_success: success at any step of the episode so far.
      done: episode over (time limit).
      error: bitmask of ERROR_* flags raised so far (see `Env.check_errors`).
      solver_limited: some physics step of the episode so far stopped at the constraint solver's
        (or its line search's) iteration limit: approximate, not an error (see `EnvConfig`).
    """

    data: Any
    obs: dict
    contacts: Any
    init: jax.Array
    occlusion: jax.Array
    occluded: jax.Array
    step: jax.Array
    success: jax.Array
    ever_success: jax.Array
    done: jax.Array
    error: jax.Array
    solver_limited: jax.Array


def occlusion_masks(
    cameras: CameraParams, focus_point, *, height: int, width: int, fraction: float = OCCLUSION_FRACTION
) -> np.ndarray:
    """(C, H, W) bool: a `fraction * side` rectangle per camera centred on `focus_point`'s pixel."""
    uv, _, valid = project_points(
        jnp.asarray(focus_point, jnp.float32)[None, None],
        cameras.K[:, None],
        cameras.R[:, None],
        cameras.t[:, None],
        height=height,
        width=width,
    )
    uv = np.asarray(uv)[:, 0, 0]
    if not np.all(np.asarray(valid)):
        raise ValueError(f"occlusion focus point {tuple(focus_point)} is outside a camera's view")
    # A whole-pixel rectangle of the same size in every camera, moved inside the image if needed.
    side_w, side_h = max(1, round(fraction * width)), max(1, round(fraction * height))
    mask = np.zeros((uv.shape[0], height, width), bool)
    for c, (u, v) in enumerate(uv):
        u0 = int(np.clip(round(u - side_w / 2), 0, width - side_w))
        v0 = int(np.clip(round(v - side_h / 2), 0, height - side_h))
        mask[c, v0 : v0 + side_h, u0 : u0 + side_w] = True
    return mask


class Env:
    """A task's batched world. Build with `make_env`.

    Attributes:
      config: the `EnvConfig`.
      task: the `TaskSpec`.
      mj_model: host `mujoco.MjModel`; mjx_model: its MJX (Warp) model.
      cameras: `CameraParams` stacked over the 2 cameras (K, R, t in OpenCV convention), exactly
        the ones the renderer uses (see `camera_params`).
      occlusion_mask: (2, H, W) bool, True where evaluation with occlusion blacks the image out.
      devices: the devices the worlds are sharded over (one: unsharded).
      mesh: a 1-D `Mesh` over `devices` with axis `SHARD_AXIS`, or None for one device.
      worlds_per_shard: `num_worlds // len(devices)`: the batch that `reset`/`step` are vmapped
        over inside a shard.
    """

    def __init__(self, config: EnvConfig, tactile: Any = None, devices=None):
        self.config = config
        self.devices = tuple(devices) if devices else ()
        if len(set(self.devices)) != len(self.devices):
            raise ValueError(f"devices must be distinct, got {list(self.devices)}")
        n_shards = max(1, len(self.devices))
        if config.num_worlds % n_shards:
            raise ValueError(
                f"num_worlds={config.num_worlds} must be a multiple of the number of "
                f"devices ({n_shards}) to shard the worlds evenly"
            )
        self.worlds_per_shard = config.num_worlds // n_shards
        self.mesh = Mesh(np.asarray(self.devices, dtype=object), (SHARD_AXIS,)) if n_shards > 1 else None
        self.task: TaskSpec = get_task(config.task)
        self.mj_model = model_lib.load_model(self.task)
        self.mj_model.opt.timestep = config.physics_dt
        if config.solver_iterations is not None:
            self.mj_model.opt.iterations = config.solver_iterations
        self.episode_steps = config.episode_steps or self.task.episode_steps
        self.contacts_per_world = config.contacts_per_world or self.task.contacts_per_world
        self.image_size = config.image_size
        self.mjx_model = _quiet_solver_limits(mjx.put_model(self.mj_model, impl="warp"))
        self._data0 = mjx.make_data(
            self.mj_model, impl="warp", naconmax=self.contacts_per_world * self.worlds_per_shard, njmax=config.njmax
        )
        self.qpos_home = jnp.asarray(model_lib.home_qpos(self.mj_model), jnp.float32)
        self.mocap_home = jnp.asarray(
            np.array(
                [self.mj_model.body_pos[b] for b in np.flatnonzero(self.mj_model.body_mocapid >= 0)], np.float32
            ).reshape(-1, 3)
        )
        self.ctrl_low = jnp.asarray(self.mj_model.actuator_ctrlrange[:, 0], jnp.float32)
        self.ctrl_high = jnp.asarray(self.mj_model.actuator_ctrlrange[:, 1], jnp.float32)
        self.cameras = self.camera_params()
        self.occlusion_mask = jnp.asarray(
            occlusion_masks(self.cameras, self.task.focus_point, height=config.image_size, width=config.image_size)
        )
        self._render_ctx = None
        self.host_renderer = None
        render_kwargs = dict(
            cam_res=(config.image_size, config.image_size),
            render_rgb=True,
            render_depth=False,
            use_textures=True,
            use_shadows=False,
            enabled_geom_groups=[0, 1, 2],
        )
        if config.render and self.mesh is not None and any(d.platform != "gpu" for d in self.devices):
            raise ValueError(
                f"rendering worlds sharded over non-GPU devices {list(self.devices)} is not "
                "supported: Warp has one CPU device, so the shards would share (and race on) one "
                "renderer's buffers; pass render=False or shard over GPUs (on one CPU device the "
                "host renderer spreads the worlds over the cores)"
            )
        if config.render and config.renderer == "host":
            # MuJoCo Warp's kernels on the host's cores, one render context per thread's worlds
            self.host_renderer = crender.HostRenderer(
                self.mj_model, self.worlds_per_shard, threads=config.render_threads, **render_kwargs
            )
        elif config.render:
            # One context holding a renderer per shard's GPU; each shard's FFI call picks its own.
            self._render_ctx = mjx.create_render_context(
                self.mj_model,
                nworld=self.worlds_per_shard,
                devices=[_warp_device(d) for d in self.devices] if self.mesh is not None else None,
                **render_kwargs,
            )
        # MuJoCo C stepping the worlds on the host (physics="mujoco"), built after the solver options
        self.cphysics = cphysics.CPhysics(self.mj_model) if config.physics == "mujoco" else None
        self.tactile = tactile  # set by `make_env` (rgbs_jax.sim.touch.TouchModel) or None

    # ------------------------------------------------------------------ cameras
    def camera_params(self) -> CameraParams:
        """K, R, t (OpenCV: x_cam = R x + t, +z forward, +y down) of the 2 cameras, stacked.

        Read from MuJoCo's own camera poses (cameras are fixed in the world) and fovy at this env's
        image size: the same numbers the batch renderer uses, so projections land on rendered pixels.
        """
        d = mujoco.MjData(self.mj_model)
        mujoco.mj_forward(self.mj_model, d)
        return mujoco_camera_params(
            d.cam_xpos.copy(),
            d.cam_xmat.copy(),
            self.mj_model.cam_fovy.copy(),
            width=self.image_size,
            height=self.image_size,
        )

    # ------------------------------------------------------------------ reset / step
    def sample_init(self, rng: jax.Array) -> jax.Array:
        """(2,) object (x, y) uniform in the task's demonstration range."""
        return jax.random.uniform(
            rng, (2,), minval=jnp.asarray(self.task.demo_low), maxval=jnp.asarray(self.task.demo_high)
        )

    def reset(self, rng: jax.Array, occluded=False) -> EnvState:
        """A new episode with the object uniform in the demo range (one world; vmap to batch)."""
        return self.reset_to(self.sample_init(rng), occluded)

    def reset_to(self, init: jax.Array, occluded=False) -> EnvState:
        """A new episode with the object at `init` (2,) = (x, y) (e.g. an evaluation state).

        `occluded` (may be traced) says when each camera's occlusion rectangle is blacked out in
        `rgb` (evaluation only; saliency and touch are never occluded): False / OCCLUDE_NEVER not
        at all, True / OCCLUDE_FROM_START for the whole episode, OCCLUDE_AFTER_TOUCH from the
        first frame with a tactile reading on.
        """
        init = jnp.asarray(init, jnp.float32)
        if init.shape != (2,):
            raise ValueError(f"init must have shape (2,) = object (x, y), got {init.shape}")
        occlusion = jnp.asarray(occluded)
        if occlusion.shape != () or not (occlusion.dtype == bool or jnp.issubdtype(occlusion.dtype, jnp.integer)):
            raise ValueError(
                f"occluded must be one bool or int (one of {OCCLUSIONS}) per world, got "
                f"shape {occlusion.shape} dtype {occlusion.dtype}"
            )
        try:  # eager call: refuse an unknown code at once (traced: clipped to the known ones)
            concrete = int(np.asarray(occlusion))
        except jax.errors.TracerArrayConversionError:
            concrete = None
        if concrete is not None and concrete not in OCCLUSIONS:
            raise ValueError(
                f"occluded must be one of {OCCLUSIONS} (never, from the start, after the first touch), got {concrete}"
            )
        occlusion = jnp.clip(occlusion.astype(jnp.int32), OCCLUDE_NEVER, OCCLUDE_AFTER_TOUCH)
        qpos, mocap_pos = self.task.place(self.qpos_home, self.mocap_home, init)
        d = self._data0.replace(qpos=qpos, qvel=jnp.zeros_like(self._data0.qvel), ctrl=self.qpos_home[: rc.NUM_JOINTS])
        if self.mocap_home.shape[0]:
            d = d.replace(mocap_pos=mocap_pos)
        if self.cphysics is not None:
            d, status = self.cphysics.step(d, 0)
            limited = (status & cphysics.STATUS_SOLVER_LIMIT) != 0
        else:
            d = mjx.forward(self.mjx_model, d)
            limited = _solver_limited(d)
        zero = jnp.zeros((), jnp.int32)
        state = EnvState(
            data=d,
            obs={},
            contacts=None,
            init=init,
            occlusion=occlusion,
            occluded=occlusion == OCCLUDE_FROM_START,
            step=zero,
            success=jnp.zeros((), bool),
            ever_success=jnp.zeros((), bool),
            done=jnp.zeros((), bool),
            error=zero,
            solver_limited=limited,
        )
        return self.observe(state)

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """One 20 Hz control step: `substeps` physics steps towards the joint targets `action`."""
        action = self._check_action(action)
        finite = jnp.all(jnp.isfinite(action))
        # A non-finite action holds the previous targets (physics stays valid) and flags the world.
        ctrl = jnp.where(finite, jnp.clip(action, self.ctrl_low, self.ctrl_high), state.data.ctrl)
        d = state.data.replace(ctrl=ctrl)

        if self.cphysics is not None:  # MuJoCo C: all substeps of all worlds in one host callback
            d, status = self.cphysics.step(d, self.config.substeps)
            overflowed = (status & cphysics.STATUS_OVERFLOW) != 0
            limited = (status & cphysics.STATUS_SOLVER_LIMIT) != 0
            bad_state = (status & cphysics.STATUS_BAD_STATE) != 0
        else:

            def substep(d, _):
                return mjx.step(self.mjx_model, d), None

            d, _ = jax.lax.scan(substep, d, None, length=self.config.substeps)
            overflowed, limited, bad_state = _overflowed(d), _solver_limited(d), jnp.zeros((), bool)
        error = state.error | jnp.where(finite, 0, ERROR_NONFINITE_ACTION)
        error = error | jnp.where(overflowed, ERROR_PHYSICS_OVERFLOW, 0)
        error = error | jnp.where(jnp.all(jnp.isfinite(d.qpos)) & ~bad_state, 0, ERROR_NONFINITE_STATE)
        new = state.replace(
            data=d, step=state.step + 1, error=error.astype(jnp.int32), solver_limited=state.solver_limited | limited
        )
        return self.observe(new)

    def _check_action(self, action) -> jax.Array:
        action = jnp.asarray(action)
        if action.shape != (rc.NUM_JOINTS,):
            raise ValueError(
                f"action must have shape ({rc.NUM_JOINTS},) for one world (vmap over worlds), got {action.shape}"
            )
        if not jnp.issubdtype(action.dtype, jnp.floating):
            raise TypeError(f"action must be a float array, got dtype {action.dtype}")
        try:  # eager call: refuse NaN/Inf at once; under jit/vmap the step flags the world instead
            concrete = np.asarray(action)
        except jax.errors.TracerArrayConversionError:
            concrete = None
        if concrete is not None and not np.all(np.isfinite(concrete)):
            raise ValueError(f"action contains non-finite values: {concrete}")
        return action.astype(jnp.float32)

    def observe(self, state: EnvState) -> EnvState:
        """`state` with its observation, contacts and success recomputed from `state.data`
        (after `reset`/`step`, or after editing the MJX data, e.g. placing an object by hand)."""
        d = state.data
        proprio = d.qpos[: rc.NUM_JOINTS]
        if self._render_ctx is not None:
            ctx = self._render_ctx.pytree()
            d = mjx.refit_bvh(self.mjx_model, d, ctx)
            packed, _, d = mjx.render(self.mjx_model, d, ctx)
            rgb = jnp.stack([mjx.get_rgb(ctx, c, packed) for c in range(len(rc.CAMERA_NAMES))])
        elif self.host_renderer is not None:
            rgb = self.host_renderer.render(d)
        else:
            s = self.image_size
            rgb = jnp.zeros((len(rc.CAMERA_NAMES), s, s, 3), jnp.float32)
        if self.tactile is not None:
            contacts, tactile, saliency = self.tactile(d, self.cameras)
        else:
            s = self.image_size
            contacts, tactile = None, jnp.zeros((rc.NUM_TACTILE_NODES,), jnp.float32)
            saliency = jnp.zeros((len(rc.CAMERA_NAMES), s, s), jnp.float32)
        occluded = state.occluded | ((state.occlusion == OCCLUDE_AFTER_TOUCH) & jnp.any(tactile > 0))
        rgb = jnp.where(occluded & self.occlusion_mask[..., None], 0.0, rgb)
        success = self.task.success(d.qpos, d.xpos)
        obs = {"proprio": proprio, "rgb": rgb, "tactile": tactile, "saliency": saliency}
        return state.replace(
            data=d,
            obs=obs,
            contacts=contacts,
            success=success,
            occluded=occluded,
            ever_success=state.ever_success | success,
            done=state.step >= self.episode_steps,
        )

    # ------------------------------------------------------------------ batched helpers
    def shard_map(self, fn: Callable, in_specs, out_specs) -> Callable:
        """`fn` on each shard's worlds (identity for one device; not jitted).

        `fn` sees a shard's `worlds_per_shard` worlds. Specs are `PartitionSpec`s (pytree prefixes):
        `P(SHARD_AXIS)` for arrays with a leading worlds axis, `P()` for replicated ones.
        """
        if self.mesh is None:
            return fn
        return _shard_map(fn, self.mesh, in_specs, out_specs)

    def _batched(self, fn: Callable) -> Callable:
        return jax.jit(self.shard_map(jax.vmap(fn), P(SHARD_AXIS), P(SHARD_AXIS)))

    @functools.cached_property
    def batch_reset(self) -> Callable:
        """jit(vmap(reset)): (num_worlds,) keys [, (num_worlds,) occluded: bool or OCCLUDE_*] -> batched state."""
        return self._batched(self.reset)

    @functools.cached_property
    def batch_reset_to(self) -> Callable:
        """jit(vmap(reset_to)): (num_worlds, 2) object (x, y) [, (num_worlds,) occluded: bool or OCCLUDE_*] -> state."""
        return self._batched(self.reset_to)

    @functools.cached_property
    def batch_step(self) -> Callable:
        """jit(vmap(step)): batched state, (num_worlds, 22) actions -> batched state."""
        return self._batched(self.step)

    def check_errors(self, state: EnvState) -> None:
        """Host-side: raises if any world flagged an error (call outside jit, e.g. after a rollout)."""
        err = np.asarray(state.error).reshape(-1)
        msgs = []
        if self.cphysics is not None:
            overflow = (
                f"filled MuJoCo C's MjData arena ({self.cphysics.mj_model.narena} bytes; "
                f"contacts or constraints were dropped); raise the model's <size memory=...>"
            )
        else:
            overflow = (
                f"overflowed MuJoCo Warp's contact/constraint buffers (naconmax="
                f"{self.contacts_per_world} per world, njmax={self.config.njmax}); "
                f"raise EnvConfig.contacts_per_world / njmax"
            )
        for bit, what in (
            (ERROR_NONFINITE_ACTION, "received a non-finite (NaN/Inf) action"),
            (ERROR_PHYSICS_OVERFLOW, overflow),
            (ERROR_NONFINITE_STATE, "reached a non-finite physics state"),
        ):
            worlds = np.flatnonzero(err & bit)
            if worlds.size:
                msgs.append(f"worlds {worlds.tolist()} {what}")
        if msgs:
            raise RuntimeError("; ".join(msgs))


def _warp_device(device) -> str | None:
    """Warp's name for a JAX device: "cuda:<i>" for a GPU, None (Warp's CPU) for a CPU."""
    return f"cuda:{device.local_hardware_id}" if device.platform == "gpu" else None


def _shard_map(fn, mesh, in_specs, out_specs):
    sm = getattr(jax, "shard_map", None)
    if sm is not None:
        return sm(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    from jax.experimental.shard_map import shard_map  # pylint: disable=import-outside-toplevel

    return shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


def _overflow_bits(d):
    """MuJoCo Warp's overflow bitmask of this world (accumulated since reset), or None."""
    return getattr(getattr(d, "_impl", None), "overflow", None)


def _overflowed(d) -> jax.Array:
    """True if MuJoCo Warp reported a contact / constraint buffer overflow for this world."""
    overflow = _overflow_bits(d)
    if overflow is None:
        return jnp.zeros((), bool)
    return jnp.any((overflow & ~SOLVER_LIMIT_BITS) != 0)


def _solver_limited(d) -> jax.Array:
    """True if a physics step of this world stopped at the solver's or line search's iteration limit."""
    overflow = _overflow_bits(d)
    if overflow is None:
        return jnp.zeros((), bool)
    return jnp.any((overflow & SOLVER_LIMIT_BITS) != 0)


def _quiet_solver_limits(mjx_model):
    """Turns off MuJoCo Warp's per-step printf for the solver-limit bits (the env reports them as
    `EnvState.solver_limited`); its buffer-overflow messages stay on."""
    opt_impl = getattr(mjx_model.opt, "_impl", None)
    if opt_impl is None or not hasattr(opt_impl, "warn_overflow"):
        return mjx_model
    quiet = opt_impl.replace(warn_overflow=int(opt_impl.warn_overflow) & ~SOLVER_LIMIT_BITS)
    return mjx_model.replace(opt=mjx_model.opt.replace(_impl=quiet))


def rollout(env: Env, state: EnvState, policy: Callable, num_steps: int, *, record: Callable | None = None):
    """`lax.scan` over time of the vmapped step (for a sharded env, one scan per shard).

    Args:
      env: the env (its `num_worlds` must equal the batch size of `state`).
      state: batched `EnvState` (leading axis num_worlds).
      policy: (batched state, t) -> (batch, 22) actions; pure JAX. For a sharded env it runs
        inside each shard and sees that shard's `worlds_per_shard` worlds.
      num_steps: control steps.
      record: optional (batched state) -> pytree recorded per step (default: nothing), with the
        worlds axis first.

    Returns:
      (final batched state, stacked records with a leading time axis or None).
    """
    vstep = jax.vmap(env.step)

    def body(s, t):
        a = policy(s, t)
        s = vstep(s, a)
        return s, (record(s) if record is not None else None)

    def run(s):
        return jax.lax.scan(body, s, jnp.arange(num_steps))

    if env.mesh is None:
        return run(state)
    # the state is worlds-major; the records are time-major (T, worlds, ...)
    return env.shard_map(run, P(SHARD_AXIS), (P(SHARD_AXIS), P(None, SHARD_AXIS)))(state)


def make_env(
    task: str, *, num_worlds: int, image_size: int = rc.IMAGE_SIZE, tactile: bool = True, devices=None, **overrides
) -> Env:
    """Builds a task's batched env.

    Args:
      task: "pick_place", "cube_push" or "rotate_cross".
      num_worlds: worlds simulated and rendered together (vmap `reset`/`step` over exactly these;
        a multiple of the number of devices).
      devices: JAX devices to shard the worlds over (None or one device: unsharded, on the
        default device); see the module docstring.
      image_size: square image side (pixels).
      tactile: simulate touch (tactile readings and saliency maps); False gives zeros.
      **overrides: other `EnvConfig` fields (render, physics ("warp" | "mujoco"; default: the
        machine's, see `EnvConfig`), renderer ("mjx" | "host"; likewise), physics_dt, njmax, ...) and
        `tactile_config` (a `rgbs_jax.tactile.TactileConfig`) / `saliency_config`
        (a `rgbs_jax.saliency.config.SaliencyConfig`).

    Returns:
      An `Env`.
    """
    tactile_config = overrides.pop("tactile_config", None)
    saliency_config = overrides.pop("saliency_config", None)
    known = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"make_env got unknown options {unknown}; known: {sorted(known)}")
    config = EnvConfig(task=task, num_worlds=num_worlds, image_size=image_size, **overrides)
    env = Env(config, devices=devices)
    if tactile:
        from rgbs_jax.sim import touch  # pylint: disable=import-outside-toplevel

        env.tactile = touch.TouchModel(env, tactile_config=tactile_config, saliency_config=saliency_config)
    return env
