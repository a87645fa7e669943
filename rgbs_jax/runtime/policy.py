"""The real-robot runtime: load an artifact, turn robot readings into actions.

Needs only jax and numpy (the policy, saliency renderer and FK are inside the exported function;
`jax.export.deserialize` rebuilds it). Two layers:

* `RuntimePolicy.infer(rgb, joints, tactile, key)`: pure, one prediction from a full observation
  history already in model units (what the exported function takes).
* `RuntimePolicy.act(observation)` / `step(observation)`: stateful. `act` converts one step of raw
  robot readings (native images, xArm degrees or radians, LEAP motor positions, tactile readings),
  pushes it into the T_o-step `ObservationHistory` and returns a whole `ActionChunk` in the robot's
  conventions with 20 Hz timestamps; `step` returns one action at a time from an `ActionQueue`,
  predicting a new chunk when the queue runs empty (diffusion_policy's `select_action`).

Streaming (the default when the artifact holds its two parts, `export_policy(streaming=...)`):
each observation step is encoded once (FK, saliency, the visual encoder and fusion -> one
condition token), and a prediction samples from the T_o cached tokens. `step` encodes an
observation as it arrives when it will be in the next prediction's window, so the prediction
itself encodes only its own, newest step: the same actions as the whole function (within float
rounding), with the encoder of T_o - 1 steps off the critical path (`python -m
rgbs_jax.bench.runtime` measures both).

An observation (one control step) is a dict:

    {"images":  {camera name: uint8 (H, W, 3) at the calibrated native resolution, RGB},
     "arm":     (6,)  xArm joint angles in `arm_unit` ("deg": the SDK default, or "rad"),
     "hand":    (16,) LEAP motor positions (rad, motor order, flat hand = pi),
     "tactile": (44,) readings (N) in the manifest's `tactile_nodes` order,
     "timestamp": optional float seconds (default time.monotonic())}

Bad readings are refused with a ValueError / TypeError naming the field and index: wrong shapes,
dtypes or image sizes, missing cameras, NaN or inf, joints outside their ranges (e.g. degrees read
as radians). Tactile readings are forces >= 0: a reading in [-tactile_noise, 0) (a sensor's
offset) is clipped to 0 with a warning, a more negative one or one above `tactile_max` N is
refused. A non-finite action out of the policy raises `NonFiniteActionError` and is never returned.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import logging
import os
import time
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np

from rgbs_jax.inference import InferenceSettings
from rgbs_jax.runtime import artifact as art
from rgbs_jax.runtime import calibration as calib
from rgbs_jax.runtime import conventions as conv
from rgbs_jax.runtime.images import preprocess_image

_log = logging.getLogger(__name__)

SALIENCY_WIDTHS = ("constant", "force")
STEP_KEYS = ("rgb", "joints", "tactile")  # one preprocessed observation step


class NonFiniteActionError(RuntimeError):
    """The policy produced a NaN or inf action; nothing was returned to send to the robot."""


_VARIANT = {"constant": "constant", "force": "force"}


@dataclasses.dataclass(frozen=True)
class ActionChunk:
    """Actions to execute, one row per control step.

    Attributes:
      arm: (n, 6) xArm joint targets in `arm_unit`.
      hand: (n, 16) LEAP motor targets (rad, motor order, flat = pi).
      timestamps: (n,) seconds: observation time + k / control_hz.
      q: (n, 22) the same targets in the model's convention (rad, JOINT_NAMES order).
      arm_unit: "deg" or "rad".
    """

    arm: np.ndarray
    hand: np.ndarray
    timestamps: np.ndarray
    q: np.ndarray
    arm_unit: str

    def __len__(self) -> int:
        return int(self.q.shape[0])

    def __getitem__(self, k: int) -> Action:
        return Action(self.arm[k], self.hand[k], float(self.timestamps[k]), self.q[k])


@dataclasses.dataclass(frozen=True)
class Action:
    arm: np.ndarray
    hand: np.ndarray
    timestamp: float
    q: np.ndarray


class ObservationHistory:
    """The last T_o steps of preprocessed observations; the first step is repeated to fill it."""

    def __init__(self, horizon: int):
        self.horizon = horizon
        self._steps: collections.deque = collections.deque(maxlen=horizon)

    def reset(self) -> None:
        self._steps.clear()

    def push(self, step: Mapping[str, np.ndarray]) -> None:
        if not self._steps:
            for _ in range(self.horizon - 1):
                self._steps.append(step)
        self._steps.append(step)

    def __len__(self) -> int:
        return len(self._steps)

    @property
    def steps(self) -> list:
        """The T_o steps, oldest first (the first one repeated until T_o have arrived)."""
        return list(self._steps)

    def stacked(self) -> dict[str, np.ndarray]:
        if not self._steps:
            raise RuntimeError("ObservationHistory is empty: push an observation first")
        return {k: np.stack([s[k] for s in self._steps]) for k in STEP_KEYS}


class ActionQueue:
    """FIFO of actions of the current chunk (the first `n_execute` of each prediction)."""

    def __init__(self, n_execute: int):
        self.n_execute = n_execute
        self._q: collections.deque = collections.deque()

    def reset(self) -> None:
        self._q.clear()

    def __len__(self) -> int:
        return len(self._q)

    def extend(self, chunk: ActionChunk) -> None:
        for k in range(min(self.n_execute, len(chunk))):
            self._q.append(chunk[k])

    def pop(self) -> Action:
        return self._q.popleft()


def _check_readings(name: str, x, n: int) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"observation[{name!r}] must be numeric of shape ({n},), got {x!r}") from None
    if a.shape != (n,):
        raise ValueError(f"observation[{name!r}] must have shape ({n},), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        i = int(np.argwhere(~np.isfinite(a))[0, 0])
        raise ValueError(f"observation[{name!r}] has a non-finite value {a[i]} at index {i}")
    return a


def _checked_inputs(arrays: Mapping[str, Any], spec: Mapping[str, Any], finite: bool = True) -> dict[str, np.ndarray]:
    """Model-unit inputs checked against the manifest's shapes: rgb uint8, the others finite
    (readings; `finite=False` for the policy's own tokens, whose non-finite values surface as a
    `NonFiniteActionError`); returned as the exported functions take them (rgb uint8, the rest
    float32)."""
    out = {}
    for k, v in arrays.items():
        a = np.asarray(v)
        want = tuple(spec[k]["shape"])
        if a.shape != want:
            raise ValueError(f"{k} must have shape {want}, got {a.shape}")
        if k == "rgb":
            if a.dtype != np.uint8:
                raise TypeError(f"rgb must be uint8, got {a.dtype}")
        elif finite and not np.all(np.isfinite(a)):
            raise ValueError(f"{k} has non-finite values at {np.argwhere(~np.isfinite(a))[0].tolist()}")
        out[k] = a if k == "rgb" else a.astype(np.float32)
    return out


def _checked_key(key) -> np.ndarray:
    key = np.asarray(key)
    if key.shape != (2,) or key.dtype != np.uint32:
        raise ValueError(f"key must be uint32 (2,) threefry key data, got {key.dtype} {key.shape}")
    return key


def _check_action(action: np.ndarray) -> None:
    bad = ~np.isfinite(action)
    if bad.any():
        t, j = (int(x) for x in np.argwhere(bad)[0])
        raise NonFiniteActionError(
            f"the policy produced a non-finite action ({action[t, j]} at "
            f"chunk step {t}, joint {j}; {int(bad.sum())} values): not sent"
        )


def _backend_platform() -> str:
    b = jax.default_backend()
    return {"gpu": "cuda"}.get(b, b)


def _as_input_dtypes(exported, weights: dict, subset: bool = False) -> dict:
    """`weights` (params.npz stores float32) cast once to the dtypes the exported function takes
    (bfloat16 for the layers of a policy exported with dtype="bfloat16"). subset: the function
    takes some of them (a streaming part: the fusion's or the head's), which are picked."""
    (avals, *_), _ = jax.tree_util.tree_unflatten(exported.in_tree, exported.in_avals)
    missing = sorted(set(avals) - set(weights))
    if missing:
        raise ValueError(
            f"the artifact's params.npz lacks {missing[:3]} ({len(missing)} weights), which its function takes"
        )
    out = {}
    for k, v in weights.items():
        if k not in avals:
            if subset:
                continue
            raise ValueError(f"the artifact's params.npz holds {k!r}, which its function does not take")
        out[k] = np.asarray(v).astype(avals[k].dtype) if v.dtype != avals[k].dtype else v
    return out


def _policy_cameras(calibration, camera_names, image_size: int, world_from_base):
    """(the parsed calibration {name: CameraCalibration}, the policy's cameras {"K", "R" (C, 3, 3),
    "t" (C, 3)} float32 at the policy image size) of a calibration JSON path or dict."""
    if isinstance(calibration, Mapping):
        cal = calib.parse_calibration(calibration, camera_names)
    else:
        cal = calib.load_calibration(calibration, camera_names)
    wfb = np.asarray(world_from_base, np.float64)
    cams = [cal[n].policy_camera(int(image_size), wfb) for n in camera_names]
    return cal, {k: np.stack([np.asarray(c[i], np.float32) for c in cams]) for i, k in enumerate(("K", "R", "t"))}


class RuntimePolicy:
    """A deployed policy (see module docstring).

    Args:
      path: the artifact file (`python -m rgbs_jax.export`).
      calibration: a calibration JSON path or dict (`rgbs_jax.runtime.calibration`), with an entry
        for each of the manifest's cameras.
      arm_unit: unit of the xArm readings and returned arm targets, "deg" (SDK default) or "rad".
      saliency_width: "constant" (the real robot's equal sigmas, App. A.2) or "force" (the
        training rendering with force-dependent width).
      n_execute: actions of each chunk that `step` executes before replanning (default the
        artifact's n_action_steps; the paper deploys DP with 8).
      seed: seed of the sampling key (advanced at every prediction).
      joint_margin: tolerance (rad) on the manifest's joint ranges (readings further outside are
        refused: e.g. LEAP positions passed without the +pi offset).
      tactile_max: largest tactile reading (N) accepted; larger ones are refused as a unit or
        wiring error (the simulated taxels read up to tens of N).
      tactile_noise: negative readings down to -tactile_noise N are clipped to 0 with a warning.
      streaming: encode each observation step once and sample from the cached tokens (module
        docstring); None: whenever the artifact holds the two parts, True: refuse an artifact
        without them, False: run the whole function on the T_o steps at every prediction.

    Attributes:
      inference: the `rgbs_jax.inference.InferenceSettings` the artifact was exported with (its
        sampler and steps, dtype, weight format, conv1d lowering, hoisting), every field given.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        calibration,
        *,
        arm_unit: str = "deg",
        saliency_width: str = "constant",
        n_execute: int | None = None,
        seed: int = 0,
        joint_margin: float = 0.05,
        tactile_max: float = 500.0,
        tactile_noise: float = 0.5,
        streaming: bool | None = None,
    ):
        self.arm_unit = conv.check_arm_unit(arm_unit)
        for name, v in (("tactile_max", tactile_max), ("tactile_noise", tactile_noise)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {name}={v!r}")
        self.tactile_max, self.tactile_noise = float(tactile_max), float(tactile_noise)
        if saliency_width not in SALIENCY_WIDTHS:
            raise ValueError(f"saliency_width must be one of {SALIENCY_WIDTHS}, got saliency_width={saliency_width!r}")
        self.manifest, members = art.read_artifact(path)
        m = self.manifest
        variant = _VARIANT[saliency_width]
        if variant not in m["variants"]:
            raise ValueError(f"saliency_width={saliency_width!r}: the artifact holds variants {m['variants']} only")
        self._exported = jax.export.deserialize(bytearray(members[art.function_member(variant)]))
        has_parts = bool(m.get("streaming")) and art.ACT_MEMBER in members and art.step_member(variant) in members
        if streaming is None:
            streaming = has_parts
        elif not isinstance(streaming, bool):
            raise ValueError(f"streaming must be True, False or None, got streaming={streaming!r}")
        elif streaming and not has_parts:
            raise ValueError(
                f"streaming=True: {os.fspath(path)} holds no per-step encoder and sampler "
                f"(fusion {m.get('fusion')!r}; exported with --no-streaming, for a fusion "
                "that reads a window of steps, or by an older version): pass streaming=False"
            )
        self.streaming = streaming
        if streaming:
            self._step_exported = jax.export.deserialize(bytearray(members[art.step_member(variant)]))
            self._act_exported = jax.export.deserialize(bytearray(members[art.ACT_MEMBER]))
        here = _backend_platform()
        if here not in self._exported.platforms:
            raise RuntimeError(
                f"the artifact was exported for {list(self._exported.platforms)}, this process runs on {here!r}"
            )
        arrays = art.load_npz(members[art.PARAMS])
        stored = {k: v for k, v in arrays.items() if k.startswith("params/")}
        self._weights = _as_input_dtypes(self._exported, stored)
        part_keys = {}
        if streaming:  # each part takes only the weights it reads (fewer buffers per call)
            for name, exp in (("step", self._step_exported), ("act", self._act_exported)):
                part = _as_input_dtypes(exp, stored, subset=True)
                bad = [k for k, v in part.items() if v.dtype != self._weights[k].dtype]
                if bad:
                    raise art.ArtifactError(
                        f"{os.fspath(path)}: the {name} function takes {bad[0]!r} as "
                        f"{part[bad[0]].dtype}, the whole function as "
                        f"{self._weights[bad[0]].dtype}: re-export the policy"
                    )
                part_keys[name] = sorted(part)
        self._norm = {k: v for k, v in arrays.items() if k.startswith("norm/")}
        self.camera_names = tuple(m["camera_names"])
        self.inference = InferenceSettings.from_policy_config_dict(m["policy_config"])
        self.image_size = int(m["image_size"])
        self.obs_horizon = int(m["obs_horizon"])
        self.n_action_steps = int(m["n_action_steps"])
        self.control_hz = float(m["control_hz"])
        self.tactile_node_names = tuple(n["name"] for n in m["tactile_nodes"])
        self.joint_ranges = None
        if m.get("joint_ranges") is not None:
            r = np.asarray(m["joint_ranges"], np.float64)
            self.joint_ranges = np.stack([r[:, 0] - joint_margin, r[:, 1] + joint_margin], -1)
        if n_execute is None:
            n_execute = self.n_action_steps
        if isinstance(n_execute, bool) or not isinstance(n_execute, int) or not (1 <= n_execute <= self.n_action_steps):
            raise ValueError(
                f"n_execute must be an int in [1, n_action_steps={self.n_action_steps}], got n_execute={n_execute!r}"
            )
        self.calibration, self._cams = _policy_cameras(
            calibration, self.camera_names, self.image_size, m["world_from_base"]
        )
        # Weights, statistics and cameras are fixed for the run: on the device once, not per call.
        self._weights, self._norm, self._cams = jax.device_put((self._weights, self._norm, self._cams))
        self._part_keys = part_keys
        self._call = jax.jit(self._exported.call)
        if streaming:
            self._step_call = jax.jit(self._step_exported.call)
            self._act_call = jax.jit(self._act_exported.call)
        self.seed = seed
        self._key = jax.random.key_data(jax.random.key(seed, impl="threefry2x32"))
        self.history = ObservationHistory(self.obs_horizon)
        self.queue = ActionQueue(n_execute)

    # -- pure -----------------------------------------------------------------------------------
    def infer(self, rgb, joints, tactile, key) -> dict[str, np.ndarray]:
        """One prediction from model-unit arrays (shapes checked).

        Args:
          rgb: uint8 (T_o, C, S, S, 3), S = manifest image_size. joints: (T_o, 22) rad, model
            convention. tactile: (T_o, 44) N. key: uint32 (2,) threefry key data.
        Returns:
          {"action": (n_action_steps, 22) rad (model convention), "saliency": (T_o, C, s, s)}.
        """
        full = {
            **_checked_inputs({"rgb": rgb, "joints": joints, "tactile": tactile}, self.manifest["inputs"]["obs"]),
            **self._cams,
        }
        key = _checked_key(key)
        out = {k: np.asarray(v) for k, v in self._call(self._weights, self._norm, full, key).items()}
        _check_action(out["action"])
        return out

    def encode_step(self, rgb, joints, tactile) -> dict[str, np.ndarray]:
        """Streaming: one observation step in model units -> {"g": (D_g,) its condition token,
        "proprio": (22,) normalized, "saliency": (C, s, s) the map the policy sees}.

        Args: rgb uint8 (C, S, S, 3), joints (22,) rad (model convention), tactile (44,) N.
        """
        self._need_streaming("encode_step")
        full = {
            **_checked_inputs(
                {"rgb": rgb, "joints": joints, "tactile": tactile}, self.manifest["streaming"]["step_obs"]
            ),
            **self._cams,
        }
        return {k: np.asarray(v) for k, v in self._step_call(self._part("step"), self._norm, full).items()}

    def infer_from_conditions(self, g, proprio, key) -> dict[str, np.ndarray]:
        """Streaming: the actions {"action": (n_action_steps, 22) rad} from the T_o steps' tokens
        g (T_o, D_g) and normalized proprio (T_o, 22) of `encode_step`, oldest first: `infer`'s
        actions for the same observations and key."""
        self._need_streaming("infer_from_conditions")
        cond = _checked_inputs({"g": g, "proprio": proprio}, self.manifest["streaming"]["cond"], finite=False)
        key = _checked_key(key)
        out = {k: np.asarray(v) for k, v in self._act_call(self._part("act"), self._norm, cond, key).items()}
        _check_action(out["action"])
        return out

    def _part(self, name: str) -> dict:
        """The weights a streaming part takes: the whole function's device buffers (no copy)."""
        return {k: self._weights[k] for k in self._part_keys[name]}

    def _need_streaming(self, what: str) -> None:
        if not self.streaming:
            raise RuntimeError(f"{what} needs streaming=True (this RuntimePolicy runs the whole function)")

    def _encoded(self, step: dict) -> dict:
        """The step's `encode_step` result, computed once (a repeated first step shares it)."""
        if "_cond" not in step:
            step["_cond"] = self.encode_step(step["rgb"], step["joints"], step["tactile"])
        return step["_cond"]

    # -- conversions ----------------------------------------------------------------------------
    def preprocess(self, observation: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """One raw observation -> {"rgb": (C, S, S, 3) uint8, "joints": (22,), "tactile": (44,)}."""
        if not isinstance(observation, Mapping):
            raise TypeError(f"observation must be a dict, got {type(observation).__name__}")
        missing = [k for k in ("images", "arm", "hand", "tactile") if k not in observation]
        if missing:
            raise ValueError(f"observation lacks {missing}; has {sorted(observation)}")
        images = observation["images"]
        if not isinstance(images, Mapping) or set(images) != set(self.camera_names):
            got = sorted(images) if isinstance(images, Mapping) else type(images).__name__
            raise ValueError(f"observation['images'] must map exactly the cameras {list(self.camera_names)}, got {got}")
        rgb = []
        for name in self.camera_names:
            img = np.asarray(images[name])
            if img.ndim != 3 or img.shape[-1] != 3:
                raise ValueError(f"observation['images'][{name!r}] must be (H, W, 3), got {img.shape}")
            self.calibration[name].check_image_size(img.shape)
            rgb.append(preprocess_image(img, self.image_size, name=f"observation['images'][{name!r}]"))
        arm = _check_readings("arm", observation["arm"], conv.NUM_ARM)
        hand = _check_readings("hand", observation["hand"], conv.NUM_HAND)
        tactile = self._check_tactile(_check_readings("tactile", observation["tactile"], len(self.tactile_node_names)))
        joints = conv.robot_to_sim(arm, hand, self.arm_unit)
        self._check_ranges(joints, arm, hand)
        return {"rgb": np.stack(rgb), "joints": joints.astype(np.float32), "tactile": tactile.astype(np.float32)}

    def _check_tactile(self, a: np.ndarray) -> np.ndarray:
        bad = np.flatnonzero((a < -self.tactile_noise) | (a > self.tactile_max))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"observation['tactile'][{i}] ({self.tactile_node_names[i]}) = {a[i]:.4g} N is "
                f"outside [-{self.tactile_noise:g}, {self.tactile_max:g}] N (tactile_noise, "
                f"tactile_max): a unit or wiring error?"
            )
        if (a < 0).any():
            i = int(np.argmin(a))
            _log.warning(
                "observation['tactile']: %d negative readings (min %.3g N at %d, %s) clipped to 0",
                int((a < 0).sum()),
                a[i],
                i,
                self.tactile_node_names[i],
            )
            a = np.maximum(a, 0.0)
        return a

    def _check_ranges(self, joints, arm, hand) -> None:
        if self.joint_ranges is None:
            return
        lo, hi = self.joint_ranges[:, 0], self.joint_ranges[:, 1]
        bad = np.flatnonzero((joints < lo) | (joints > hi))
        if bad.size == 0:
            return
        i = int(bad[0])
        (alo, hlo), (ahi, hhi) = (conv.sim_to_robot(lo, self.arm_unit), conv.sim_to_robot(hi, self.arm_unit))
        if i < conv.NUM_ARM:
            raise ValueError(
                f"observation['arm'][{i}] (joint{i + 1}) = {arm[i]:.4g} {self.arm_unit} "
                f"is outside the joint range [{alo[i]:.4g}, {ahi[i]:.4g}] "
                f"{self.arm_unit} (arm_unit={self.arm_unit!r})"
            )
        k = int(conv.SIM_FROM_LEAP[i - conv.NUM_ARM])  # LEAP motor of sim joint i
        raise ValueError(
            f"observation['hand'][{k}] (LEAP motor {conv.LEAP_MOTOR_NAMES[k]}) = "
            f"{hand[k]:.4g} rad is outside the joint range [{hlo[k]:.4g}, {hhi[k]:.4g}]"
            " (LEAP convention: the flat hand reads pi)"
        )

    def to_robot(self, q, t0: float) -> ActionChunk:
        """(n, 22) model-convention targets -> ActionChunk in the robot's conventions."""
        q = np.asarray(q, np.float64)
        arm, hand = conv.sim_to_robot(q, self.arm_unit)
        ts = t0 + np.arange(q.shape[0], dtype=np.float64) / self.control_hz
        return ActionChunk(arm=arm, hand=hand, timestamps=ts, q=q, arm_unit=self.arm_unit)

    # -- stateful -------------------------------------------------------------------------------
    def session(self, seed: int | None = None) -> RuntimePolicy:
        """A policy with its own episode state (observation history, action queue, sampling key
        from `seed`, default this policy's seed) sharing this one's loaded functions, weights and
        calibration: what a policy server gives each connected client (`rgbs_jax.runtime.serve`).
        A session of seed s returns the actions of a freshly loaded `RuntimePolicy(seed=s)`."""
        other = copy.copy(self)
        seed = self.seed if seed is None else seed
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed must be an int, got seed={seed!r}")
        other.seed = int(seed)
        other._key = jax.random.key_data(jax.random.key(other.seed, impl="threefry2x32"))
        other.history = ObservationHistory(self.obs_horizon)
        other.queue = ActionQueue(self.queue.n_execute)
        other.__dict__.pop("last_saliency", None)
        return other

    def reset(self) -> None:
        """Clears the observation history and the action queue (call at the start of an episode)."""
        self.history.reset()
        self.queue.reset()

    def _next_key(self) -> np.ndarray:
        k = jax.random.wrap_key_data(self._key, impl="threefry2x32")
        k, sub = jax.random.split(k)
        self._key = jax.random.key_data(k)
        return np.asarray(jax.random.key_data(sub))

    def act(self, observation: Mapping[str, Any], key=None) -> ActionChunk:
        """Pushes one observation into the history and predicts an action chunk.

        Args:
          observation: one step of robot readings (module docstring).
          key: optional uint32 (2,) key data (default: the runtime's own advancing key).
        Returns:
          ActionChunk of n_action_steps actions, timestamps from the observation's time at 20 Hz.
        """
        t0 = observation.get("timestamp") if isinstance(observation, Mapping) else None
        step = self.preprocess(observation)
        self.history.push(step)
        key = self._next_key() if key is None else key
        if self.streaming:
            conds = [self._encoded(s) for s in self.history.steps]
            out = self.infer_from_conditions(
                np.stack([c["g"] for c in conds]), np.stack([c["proprio"] for c in conds]), key
            )
            self.last_saliency = np.stack([c["saliency"] for c in conds])
        else:
            h = self.history.stacked()
            out = self.infer(h["rgb"], h["joints"], h["tactile"], key)
            self.last_saliency = out["saliency"]
        return self.to_robot(out["action"], time.monotonic() if t0 is None else float(t0))

    def step(self, observation: Mapping[str, Any]) -> Action:
        """One action for this control step (a new chunk is predicted when the queue is empty).

        Every observation enters the history, also while queued actions are being executed. In
        streaming mode one that will be in the next prediction's T_o steps is encoded now.
        """
        if len(self.queue) == 0:
            self.queue.extend(self.act(observation))
        else:
            step = self.preprocess(observation)
            self.history.push(step)
            # len(queue) more observations arrive up to and including the next prediction's
            if self.streaming and len(self.queue) <= self.obs_horizon - 1:
                self._encoded(step)
        return self.queue.pop()


def load(path: str | os.PathLike, calibration, **kw) -> RuntimePolicy:
    """`RuntimePolicy(path, calibration, **kw)`."""
    return RuntimePolicy(path, calibration, **kw)
