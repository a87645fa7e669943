"""Typed, validated experiment configs for `python -m rgbs_jax.train` / `rgbs_jax.evaluate`.

A `TrainConfig` is built in layers, each a nested dict merged over the previous one:

    preset ("paper" | "gpu" | "cpu")  <-  file (--config x.toml / x.json)  <-  --set a.b=v

A preset is a named, typed `Preset` of section configs per (task, head) (`PRESET_REGISTRY`,
`get_preset`); its layer (`preset_dict`) is the fields it sets. `TrainConfig.from_dict` validates
every field (a bad value raises ValueError/TypeError naming the dotted field and the value) and
resolves what depends on other fields: the optimiser defaults of the head (Table 6), the policy
(`PolicySection.from_dict`: `paper_config` / `tiny_config` of head and fusion, then the
`head_config` / `fusion_config` fields of the layers) into the typed `rgbs_jax.policy.PolicyConfig`
of its head's and fusion's configs, and the fusion's image size (= the augmented crop of the
dataset image). `TrainConfig.to_dict()` is that resolved config; loading it again gives the same
config (it is saved as `<run>/config.json` and inside every checkpoint).

Sections (TOML tables), with the paper's defaults:

    name = "pick_place_dp_rgbs"     run name: outputs in <runs_dir>/<name>/
    preset = "paper"                 "paper" (Table 6), "gpu" (one short GPU run) or "cpu" (tiny,
                                     a 2-core CPU in < 1 h): `paper_preset`, `gpu_preset`, `cpu_preset`
    task = "pick_place"              "pick_place" | "cube_push" | "rotate_cross"
    physics = "mujoco" | "warp"      who steps the simulation in collection and evaluation
                                     (`rgbs_jax.sim.EnvConfig.physics`); a preset takes the
                                     machine's default ("mujoco" on a CPU backend, "warp" on a
                                     GPU); a run stored before the field used "warp"
    [policy]   head = "dp", fusion = "rgbs", size = "paper" | "tiny", obs_horizon, action_horizon,
               n_action_steps (None: the size's), [policy.head_config] / [policy.fusion_config]
               overrides of the head / fusion config fields; policy.fusion_config.rgb_init =
               "random" (default) | "pretrained:DIR" (a `python -m rgbs_jax.pretrain` trunk, the
               stand-in for ImageNet; the job makes its default DIR
               <runs_dir>/pretrained/trunk_w<width>_group_<image_size>px first when missing)
    [saliency] rgbs_jax.saliency.config.SaliencyConfig fields (rendered on the fly from the stored
               dense contacts in training and by the env in evaluation)
    [data]     dataset (path; None: <runs_dir>/data/<task>_<image_size>px.zarr), num_demos,
               image_size, augment ("crop" | "shift" | "none"), crop_ratio, pad, proprio_min_range,
               tactile_min_range, proprio_noise, val_episodes, erase_prob, erase_fraction
    [optim]    optimizer ("adam" | "adamw"), lr, weight_decay, warmup_steps, schedule
               ("cosine" | "constant"), grad_clip, ema_decay, ema_power (None = the head's defaults)
    [train]    steps, batch_size, seed, log_every, save_every, keep, best_by ("loss" | "success"),
               eval_every, open_loop_every, open_loop_windows, clip_pretrain_steps,
               clip_pretrain_lr (VT-CLIP stage 1 of the clip fusion)
    [eval]     episodes (None: all evaluation states), steps (None: the task's episode length),
               conditions, sampler, num_inference_steps, videos, video_every, seed,
               solver_iterations, states ("all" | "demo_range" | "outer_ring")
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from envs.robot.constants import IMAGE_SIZE
from envs.tasks import OCCLUSION_FRACTION, get_task
from envs.tasks import TASKS as _TASK_REGISTRY
from envs.tasks.base import EVAL_STATE_SETS
from rgbs_jax.data.augment import AugmentConfig, crop_size
from rgbs_jax.experts.kinds import EXPERTS, effective_expert, expert_suffix
from rgbs_jax.saliency.config import SaliencyConfig
from rgbs_jax.serialize import jsonable

if TYPE_CHECKING:
    from rgbs_jax.models.fusion import FusionConfig
    from rgbs_jax.models.head_base import HeadConfig
    from rgbs_jax.policy import PolicyConfig

PRESETS = ("paper", "gpu", "cpu")  # the names of `PRESET_REGISTRY` (named, typed `Preset`s)
# `rgbs_jax.sim.cphysics.PHYSICS_BACKENDS`, stated here so that reading a config does not import the
# simulator (tests/sim/test_cphysics.py keeps the two equal).
PHYSICS_BACKENDS = ("warp", "mujoco")
TASKS = tuple(_TASK_REGISTRY)  # the task registry's names (envs/tasks)
# The head registry (`rgbs_jax.models.heads.HEADS`) imports every network; its names are stated here
# so that reading a config does not, and tests/train/test_train_config.py keeps the two equal.
HEADS = ("dp", "act", "bc_mlp")
# Likewise the fusion registry's names (`rgbs_jax.models.fusion.FUSIONS`) and the computation dtypes
# of `rgbs_jax.models.precision.DTYPES`, kept equal to them by the same test.
FUSIONS = ("vision", "concat", "film", "cross_attn", "clip", "rgbs", "rgbs_late", "rgbs_mid", "rgb_overlay")
DTYPES = ("float32", "bfloat16")
SIZES = ("paper", "tiny")
OPTIMIZERS = ("adam", "adamw")
SCHEDULES = ("cosine", "constant")
# Evaluation conditions: full images; the occlusion rectangles black from the first frame (the
# paper's simulation protocol, Table 1); black from the first touch on (the paper's real-world
# "mask after the interaction stage"; `rgbs_jax.sim.env.OCCLUDE_AFTER_TOUCH`); or occluded from the
# first frame with touch removed from the policy's input only ("occluded_no_touch": all-zero
# saliency maps and zero tactile readings, as the sensors read without contact; physics, env state
# and recorded contacts as under "occluded"), so that it differs from "occluded" by touch alone
# (same states and, per state, the same sampling noise: `rgbs_jax.evaluate`). The first two are the
# default evaluation.
CONDITIONS = ("normal", "occluded", "occluded_after_touch", "occluded_no_touch")
DEFAULT_CONDITIONS = CONDITIONS[:2]
CONDITION_LABELS = {
    "normal": "Normal",
    "occluded": "Occluded",
    "occluded_after_touch": "Occluded after touch",
    "occluded_no_touch": "Occluded, no touch",
}
CONDITION_COLORS = {
    "normal": (70, 110, 200),
    "occluded": (200, 90, 70),
    "occluded_after_touch": (225, 160, 40),
    "occluded_no_touch": (140, 80, 170),
}
SALIENCY_SOURCES = ("contacts", "nodes")  # DataConfig.saliency_source: dense contacts or the 44 FK-placed nodes
EVAL_STATES = EVAL_STATE_SETS  # envs/tasks/base.py's names of the evaluation-state sets
CONFIG_FORMAT = "rgbs_jax.train_config"

# Table 6 (App. E): optimiser, learning rate, weight decay per head (sim rows). Warmup 500 steps and
# cosine decay as diffusion_policy / LeRobot; EMA as diffusion_policy (power 0.75, max 0.9999).
PAPER_OPTIM = {
    "dp": dict(optimizer="adam", lr=1e-4, weight_decay=1e-6, b1=0.95),  # diffusion_policy betas
    "act": dict(optimizer="adamw", lr=1e-5, weight_decay=1e-4, b1=0.9),  # torch AdamW defaults
    "bc_mlp": dict(optimizer="adamw", lr=1e-4, weight_decay=1e-4, b1=0.9),
}


def _err(field: str, value, want: str):
    return ValueError(f"config field {field} must be {want}, got {field}={value!r}")


def _pos_int(field, v, minimum=1):
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise _err(field, v, f"an int >= {minimum}")


def _pos_float(field, v, allow_zero=False):
    if (
        isinstance(v, bool)
        or not isinstance(v, (int, float))
        or not math.isfinite(v)
        or v < 0
        or (v == 0 and not allow_zero)
    ):
        raise _err(field, v, "a finite number " + (">= 0" if allow_zero else "> 0"))


def _choice(field, v, choices):
    if v not in choices:
        raise _err(field, v, f"one of {list(choices)}")


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Demonstrations and image augmentation.

    Attributes:
      dataset: zarr dataset path; None: `<runs_dir>/data/<task>_<image_size>px.zarr` (collected
        there by `rgbs_jax.collect` if missing).
      num_demos: episodes to collect when the dataset is missing (None: the task's paper count).
      image_size: stored / simulated image side (px); the policy sees the augmented crop.
      augment, crop_ratio, pad: `rgbs_jax.data.AugmentConfig` (crop 0.95 as diffusion_policy).
      collect_worlds: worlds simulated together when collecting the missing dataset.
      collect_steps: control steps simulated per collected episode (None: the task's episode
        length); an episode is stored up to shortly after the expert finishes, so a limit just
        above the expert's longest episode only saves simulation.
      proprio_min_range, tactile_min_range: the normalizer's range of each proprioception (rad)
        and tactile (N) dimension is at least this wide (`fit_normalizer`'s min_range), so a
        joint or taxel that hardly varies in the demonstrations is not scaled up by 1000x.
      proprio_noise: standard deviation of Gaussian noise added to the normalized proprioception
        the policy observes in training (not to the action targets), so that a state slightly off
        the demonstrations does not meet a policy that has only seen the exact demonstrated joint
        angles (0: off).
      val_episodes: the dataset's last episodes held out of training; the open-loop action error
        is measured on them (`train.open_loop_every`). A missing dataset is collected with
        num_demos + val_episodes episodes, so the policy still trains on num_demos.
      expert: the scripted expert that collects the dataset (`rgbs_jax.experts.registry`):
        "touch" (default): aims at a pose estimate that is DART-style noisy on a share of the
        episodes and corrects its grasp from the tactile readings and joint angles, standing in
        for a teleoperator's contact-rich corrections (issue 33); "perfect": aims at the true
        pose, never corrects (every dataset before issue 33; a stored run without this field
        resolves to it). A task without a touch expert (cube_push: its pusher, the backs of the
        fingers, carries no tactile node) collects with "perfect" either way, and its dataset
        keeps the old name.
      aim_noise_share: the touch expert's share of noisy-aim episodes (0: every aim exact).
      erase_prob, erase_fraction: random erasing of the training RGB (`erase_images`; not the
        paper's protocol, so off by default): each camera image of a sample, with probability
        erase_prob, gets a black square of erase_fraction x its side at a uniform position (the
        sample's T_o frames alike); the saliency stays. erase_fraction defaults to the
        evaluation's occlusion size (`envs.tasks.OCCLUSION_FRACTION`, 0.36).
      saliency_source: which contacts the training saliency is rendered from. "contacts"
        (default): the simulator's dense contacts stored with the dataset. "nodes": the 44 tactile
        nodes placed by forward kinematics from the stored joint angles, their readings as
        magnitudes (`rgbs_jax.data.lerobot.with_node_contacts`, applied by `train.load_data`):
        what the exported artifact and the robot runtime render (`observation.node_saliency`), and
        all a real (LeRobot) dataset has. A dataset imported with `--saliency nodes` already holds
        the nodes as its contacts, so either choice trains on node saliency there.
    """

    dataset: str | None = None
    num_demos: int | None = None
    collect_steps: int | None = None
    expert: str = "touch"
    aim_noise_share: float = 0.5
    proprio_min_range: float = 0.2
    tactile_min_range: float = 1.0
    proprio_noise: float = 0.0
    val_episodes: int = 0
    image_size: int = IMAGE_SIZE
    augment: str = "crop"
    crop_ratio: float = 0.95
    pad: int = 4
    collect_worlds: int = 16
    erase_prob: float = 0.0
    erase_fraction: float = OCCLUSION_FRACTION
    saliency_source: str = "contacts"

    def __post_init__(self):
        if self.dataset is not None and not isinstance(self.dataset, str):
            raise _err("data.dataset", self.dataset, "a path string or None")
        if self.num_demos is not None:
            _pos_int("data.num_demos", self.num_demos)
        _pos_int("data.image_size", self.image_size, 16)
        if self.augment is None:  # `--set data.augment=none` parses to None: the same choice
            object.__setattr__(self, "augment", "none")
        _choice("data.augment", self.augment, ("crop", "shift", "none"))
        if not (isinstance(self.crop_ratio, (int, float)) and 0 < self.crop_ratio <= 1):
            raise _err("data.crop_ratio", self.crop_ratio, "in (0, 1]")
        _pos_int("data.pad", self.pad, 0)
        _pos_int("data.collect_worlds", self.collect_worlds)
        _pos_int("data.val_episodes", self.val_episodes, 0)
        _pos_float("data.proprio_noise", self.proprio_noise, allow_zero=True)
        _pos_float("data.proprio_min_range", self.proprio_min_range, allow_zero=True)
        _pos_float("data.tactile_min_range", self.tactile_min_range, allow_zero=True)
        _pos_float("data.erase_prob", self.erase_prob, allow_zero=True)
        if self.erase_prob > 1:
            raise _err("data.erase_prob", self.erase_prob, "a probability in [0, 1]")
        _pos_float("data.erase_fraction", self.erase_fraction)
        if self.erase_fraction > 1:
            raise _err("data.erase_fraction", self.erase_fraction, "in (0, 1]")
        if self.collect_steps is not None:
            _pos_int("data.collect_steps", self.collect_steps)
        _choice("data.expert", self.expert, EXPERTS)
        _choice("data.saliency_source", self.saliency_source, SALIENCY_SOURCES)
        _pos_float("data.aim_noise_share", self.aim_noise_share, allow_zero=True)
        if self.aim_noise_share > 1:
            raise _err("data.aim_noise_share", self.aim_noise_share, "a probability in [0, 1]")

    def augment_config(self) -> AugmentConfig:
        return AugmentConfig(kind=self.augment, crop_ratio=float(self.crop_ratio), pad=self.pad)

    @property
    def policy_image_size(self) -> int:
        """Side (px) of the images the policy sees (the crop of `image_size`)."""
        return crop_size(self.augment_config(), (self.image_size, self.image_size))[0]


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Optimiser (optax) and EMA. None fields take the head's paper values (`PAPER_OPTIM`).

    Attributes:
      optimizer: "adam" (L2-free Adam; weight decay added to the gradient as torch.optim.Adam) or
        "adamw" (decoupled weight decay).
      lr: peak learning rate; weight_decay: decay coefficient.
      warmup_steps: linear warmup from 0 to lr; schedule: "cosine" decay to 0 at train.steps, or
        "constant" after warmup.
      grad_clip: global-norm clip (None: off).
      ema_decay: max EMA decay; ema_power: diffusion_policy's warmup of the decay,
        decay_k = min(ema_decay, 1 - (1 + k) ** -ema_power); ema_decay 0 turns EMA off.
    """

    optimizer: str | None = None
    lr: float | None = None
    weight_decay: float | None = None
    warmup_steps: int = 500
    schedule: str = "cosine"
    grad_clip: float | None = None
    ema_decay: float = 0.9999
    ema_power: float = 0.75
    b1: float | None = None
    b2: float = 0.999
    eps: float = 1e-8

    def __post_init__(self):
        if self.optimizer is not None:
            _choice("optim.optimizer", self.optimizer, OPTIMIZERS)
        if self.lr is not None:
            _pos_float("optim.lr", self.lr)
        if self.weight_decay is not None:
            _pos_float("optim.weight_decay", self.weight_decay, allow_zero=True)
        _pos_int("optim.warmup_steps", self.warmup_steps, 0)
        _choice("optim.schedule", self.schedule, SCHEDULES)
        if self.grad_clip is not None:
            _pos_float("optim.grad_clip", self.grad_clip)
        if not (isinstance(self.ema_decay, (int, float)) and 0 <= self.ema_decay < 1):
            raise _err("optim.ema_decay", self.ema_decay, "in [0, 1)")
        _pos_float("optim.ema_power", self.ema_power)
        for f in ("b1", "b2"):
            v = getattr(self, f)
            if v is None and f == "b1":
                continue
            if not (isinstance(v, (int, float)) and 0 <= v < 1):
                raise _err(f"optim.{f}", v, "in [0, 1)")
        _pos_float("optim.eps", self.eps)

    def resolved(self, head: str) -> OptimConfig:
        base = PAPER_OPTIM[head]
        return dataclasses.replace(self, **{k: v for k, v in base.items() if getattr(self, k) is None})


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """The training loop.

    Attributes:
      steps: optimiser steps (Table 6: 120K).
      batch_size: global batch (split over devices; must divide by their number).
      seed: seeds parameters, data sampling and noise (one key, split per step).
      log_every: steps between metric rows (CSV, TensorBoard, progress bar).
      save_every: steps between checkpoints (a SIGKILL loses at most this many steps).
      keep: checkpoints kept besides the best.
      best_by: "loss" (mean training loss of the last log interval at save time) or "success"
        (mean closed-loop success over the conditions; needs eval_every).
      eval_every: steps between closed-loop evaluations during training (0: only at the end).
      open_loop_every: steps between open-loop action errors (0: off): action chunks sampled from
        the EMA weights on `open_loop_windows` fixed training windows and as many held-out ones
        (`data.val_episodes`), against the demonstrations and against the mean-action predictor
        (`val/*` in metrics.csv, TensorBoard and the progress bar).
      open_loop_windows: windows per open-loop measurement (each split).
      clip_pretrain_steps: VT-CLIP stage-1 steps before policy training, for the ``clip`` fusion
        only (App. D; `train.pretrain_vtclip`): its vision and tactile encoders are trained with
        the symmetric CLIP loss on the run's own demonstrations, then frozen. 0 leaves them
        random (an ablation, not the paper's baseline). The paper gives no count; 5000 is ours.
      clip_pretrain_lr: stage-1 AdamW peak learning rate (linear warmup over the first tenth,
        cosine to 0; weight decay 1e-4).
      wandb: a Weights & Biases project to log to beside TensorBoard (config, metrics, the final
        evaluation's videos; `rgbs_jax.metrics.open_wandb`, the `wandb` extra), or None (the
        default: no W&B). A resume may change it.
    """

    steps: int = 120_000
    batch_size: int = 64
    seed: int = 0
    log_every: int = 100
    save_every: int = 5000
    keep: int = 3
    best_by: str = "loss"
    eval_every: int = 0
    open_loop_every: int = 0
    open_loop_windows: int = 64
    clip_pretrain_steps: int = 5000
    clip_pretrain_lr: float = 3e-4
    wandb: str | None = None

    def __post_init__(self):
        if self.wandb is not None and (not isinstance(self.wandb, str) or not self.wandb.strip()):
            raise _err("train.wandb", self.wandb, "a W&B project name or None")
        for f in ("steps", "batch_size", "log_every", "save_every", "keep", "open_loop_windows"):
            _pos_int(f"train.{f}", getattr(self, f))
        _pos_int("train.clip_pretrain_steps", self.clip_pretrain_steps, 0)
        _pos_float("train.clip_pretrain_lr", self.clip_pretrain_lr)
        _pos_int("train.seed", self.seed, 0)
        _pos_int("train.eval_every", self.eval_every, 0)
        _pos_int("train.open_loop_every", self.open_loop_every, 0)
        _choice("train.best_by", self.best_by, ("loss", "success"))
        if self.best_by == "success" and self.eval_every == 0:
            raise ValueError("config field train.best_by='success' needs train.eval_every > 0, got train.eval_every=0")


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Closed-loop evaluation (`rgbs_jax.evaluate`).

    Attributes:
      episodes: evaluation initial states used, the first N of the task's (121 / 60 / 50);
        None: all.
      steps: control steps per episode (None: the task's episode_steps: 400 for pick_place, 300
        for the others).
      conditions: subset of `CONDITIONS` ("normal", "occluded", "occluded_after_touch",
        "occluded_no_touch"), all run in one compiled rollout (default: normal and occluded, as the paper's Table 1).
      sampler, num_inference_steps: DP sampler at evaluation (None: the head config's).
      videos: episodes per condition saved as mp4 (`<eval>/videos/<condition>_<i>.mp4`: RGB with the
        saliency overlaid in a colour map, condition, step and success written on the frame).
      video_every: record every k-th frame for the videos.
      seed: sampling noise of the policy.
      solver_iterations: MuJoCo's constraint solver iteration limit in the evaluation env (None:
        the model's, 100); episodes with steps that reach it are noted, not failed.
      states: which evaluation states: "all", "demo_range" (those inside the task's
        demonstration rectangle: 49 of pick_place's 121) or "outer_ring" (the others, 72);
        `episodes` then takes N of them spread over the set ("all": the first N).
    """

    episodes: int | None = None
    steps: int | None = None
    conditions: tuple[str, ...] = DEFAULT_CONDITIONS
    sampler: str | None = None
    num_inference_steps: int | None = None
    videos: int = 2
    video_every: int = 2
    seed: int = 0
    solver_iterations: int | None = None
    states: str = "all"

    def __post_init__(self):
        if self.episodes is not None:
            _pos_int("eval.episodes", self.episodes)
        if self.steps is not None:
            _pos_int("eval.steps", self.steps)
        conds = tuple(self.conditions) if isinstance(self.conditions, (list, tuple)) else self.conditions
        if (
            not isinstance(conds, tuple)
            or not conds
            or any(c not in CONDITIONS for c in conds)
            or len(set(conds)) != len(conds)
        ):
            raise _err("eval.conditions", self.conditions, f"distinct names from {list(CONDITIONS)}")
        object.__setattr__(self, "conditions", conds)
        if self.sampler is not None:
            _choice("eval.sampler", self.sampler, ("ddpm", "ddim"))
        if self.num_inference_steps is not None:
            _pos_int("eval.num_inference_steps", self.num_inference_steps)
        _pos_int("eval.videos", self.videos, 0)
        _pos_int("eval.video_every", self.video_every)
        _pos_int("eval.seed", self.seed, 0)
        if self.solver_iterations is not None:
            _pos_int("eval.solver_iterations", self.solver_iterations)
        _choice("eval.states", self.states, EVAL_STATES)


# The policy section's fields as a layer (file, --set) names them; `PolicySection.to_dict` writes them.
_POLICY_FIELDS = (
    "head",
    "fusion",
    "size",
    "obs_horizon",
    "action_horizon",
    "n_action_steps",
    "head_config",
    "fusion_config",
    "dtype",
)


@dataclasses.dataclass(frozen=True)
class PolicySection:
    """Which policy: the `rgbs_jax.policy.PolicyConfig` the experiment trains, and the two choices
    it was derived with. A layer's policy table (`_POLICY_FIELDS`) becomes one in `from_dict`.

    Attributes:
      config: the `PolicyConfig` (head and fusion names, their typed configs
        `rgbs_jax.models.{diffusion,act,bc_mlp}` / `rgbs_jax.models.fusion.FusionConfig`, the
        horizons); its fusion's image_size is the augmented data image (`TrainConfig` checks).
      size: "paper" (`policy.paper_config`, Table 6 / App. E) or "tiny" (`policy.tiny_config`):
        where the fields a layer does not set come from.
      dtype: None, or the computation dtype of the fusion's trunks and of the diffusion head,
        "float32" | "bfloat16" (mixed precision: bfloat16 arithmetic, float32 weights and optimizer
        state; `rgbs_jax.models.precision`); sets fusion_config.dtype and head_config.dtype.
    """

    config: PolicyConfig = dataclasses.field(default_factory=lambda: _policy_config({}, DataConfig().policy_image_size))
    size: str = "paper"
    dtype: str | None = None

    def __post_init__(self):
        from rgbs_jax.policy import PolicyConfig  # pylint: disable=import-outside-toplevel

        _choice("policy.size", self.size, SIZES)
        if self.dtype is not None:
            _choice("policy.dtype", self.dtype, DTYPES)
        if not isinstance(self.config, PolicyConfig) or self.config.fusion is None:
            raise TypeError(f"policy.config must be a PolicyConfig with a fusion, got {self.config!r}")
        if self.dtype is not None and self.config.with_dtype(self.dtype) != self.config:
            raise ValueError(f"config field policy.dtype={self.dtype!r} contradicts the policy's dtypes")

    @property
    def head(self) -> str:
        return self.config.head

    @property
    def fusion(self) -> str:
        return self.config.fusion.name

    def to_dict(self) -> dict:
        """The section as a layer names it: the config's fields flat, its fusion's name as `fusion`."""
        pc = self.config.to_dict()
        return {
            **{k: pc[k] for k in ("head", "obs_horizon", "action_horizon", "n_action_steps", "head_config")},
            "fusion": self.fusion,
            "fusion_config": {k: v for k, v in pc["fusion"].items() if k != "name"},
            "size": self.size,
            "dtype": self.dtype,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], image_size: int) -> PolicySection:
        """The section a layer's policy table describes, for square fusion images of `image_size` px:
        the size's config of (head, fusion), its fields overridden by the table's (a bad field or
        value raises ValueError naming the config field)."""
        return cls(config=_policy_config(d, image_size), size=d.get("size", "paper"), dtype=d.get("dtype"))


def _check_policy_layer(d: Mapping[str, Any]) -> None:
    """Refuses a layer's policy table whose names, sizes or tables are bad, naming the field."""
    _choice("policy.head", d.get("head", "dp"), HEADS)
    if d.get("dtype") is not None:
        _choice("policy.dtype", d["dtype"], DTYPES)
    _choice("policy.fusion", d.get("fusion", "rgbs"), FUSIONS)
    _choice("policy.size", d.get("size", "paper"), SIZES)
    for f in ("obs_horizon", "action_horizon", "n_action_steps"):
        if d.get(f) is not None:
            _pos_int(f"policy.{f}", d[f])
    for f in ("head_config", "fusion_config"):
        if not isinstance(d.get(f, {}), Mapping):
            raise _err(f"policy.{f}", d[f], "a table of field overrides")
    if "name" in d.get("fusion_config", {}):
        raise ValueError(
            "config field policy.fusion_config.name is set by policy.fusion; got "
            f"policy.fusion_config.name={d['fusion_config']['name']!r}"
        )


def _check_fusion_image(got, image_size: int) -> None:
    """Refuses a fusion image size other than the augmented data image's, naming the field."""
    if tuple(got) != (image_size, image_size):
        raise ValueError(
            f"config field policy.fusion_config.image_size must equal the "
            f"augmented data image ({image_size}, {image_size}), got {tuple(got)}"
        )


def _policy_config(d: Mapping[str, Any], image_size: int) -> PolicyConfig:
    """The `PolicyConfig` a layer's policy table describes (`PolicySection.from_dict`)."""
    from rgbs_jax import policy  # pylint: disable=import-outside-toplevel
    from rgbs_jax.models import heads  # pylint: disable=import-outside-toplevel

    _check_policy_layer(d)
    head, fusion, dtype = d.get("head", "dp"), d.get("fusion", "rgbs"), d.get("dtype")
    head_over, fusion_over = dict(d.get("head_config", {})), dict(d.get("fusion_config", {}))
    base = (policy.paper_config if d.get("size", "paper") == "paper" else policy.tiny_config)(head, fusion)
    try:
        fover = {k: tuple(v) if isinstance(v, list) else v for k, v in fusion_over.items()}
        _check_fusion_image(fover.get("image_size", (image_size, image_size)), image_size)
        fover["image_size"] = (image_size, image_size)
        if fover.get("pretrained") and "norm" not in fover:
            fover = policy.with_encoder_norm(fover)  # ImageNet weights: frozen BatchNorm
        fusion_config = base.fusion.replace(**fover)
    except TypeError as e:
        raise ValueError(f"config field policy.fusion_config: {e}") from None
    horizon = d.get("action_horizon") or base.action_horizon
    hdict = {**base.head_config.to_dict(), "horizon": horizon, **head_over}
    if hdict["horizon"] != horizon:
        raise ValueError(
            f"config field policy.head_config.horizon ({hdict['horizon']}) must equal policy.action_horizon ({horizon})"
        )
    try:
        head_config = heads.head_config_from_dict(head, hdict)
    except TypeError as e:
        raise ValueError(f"config field policy.head_config: {e}") from None
    pc = policy.PolicyConfig(
        fusion=fusion_config,
        head=head,
        head_config=head_config,
        obs_horizon=d.get("obs_horizon") or base.obs_horizon,
        action_horizon=horizon,
        n_action_steps=d.get("n_action_steps") or base.n_action_steps,
    )
    if dtype is None:
        return pc
    for sec, over in (("fusion_config", fusion_over), ("head_config", head_over)):
        if over.get("dtype", dtype) != dtype:
            raise ValueError(
                f"config field policy.{sec}.dtype ({over['dtype']!r}) contradicts "
                f"policy.dtype ({dtype!r}); set one of them"
            )
    return pc.with_dtype(dtype)


_SECTIONS = {
    "policy": PolicySection,
    "saliency": SaliencyConfig,
    "data": DataConfig,
    "optim": OptimConfig,
    "train": LoopConfig,
    "eval": EvalConfig,
}
_TOP = ("name", "preset", "task", "runs_dir", "physics")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A whole experiment (module docstring). Build with `TrainConfig.from_dict` / `load_config`.

    `policy_config` is `policy.config`, the `rgbs_jax.policy.PolicyConfig`.
    """

    name: str = "pick_place_dp_rgbs"
    preset: str = "paper"
    task: str = "pick_place"
    runs_dir: str = "runs"
    # "warp": what every run stored before this field simulated with (presets set the machine's)
    physics: str = "warp"
    policy: PolicySection = dataclasses.field(default_factory=PolicySection)
    saliency: SaliencyConfig = dataclasses.field(default_factory=SaliencyConfig)
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
    train: LoopConfig = dataclasses.field(default_factory=LoopConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name or "/" in self.name or self.name.startswith("."):
            raise _err("name", self.name, "a non-empty file name")
        _choice("preset", self.preset, PRESETS)
        _choice("task", self.task, TASKS)
        _choice("physics", self.physics, PHYSICS_BACKENDS)
        if not isinstance(self.runs_dir, str) or not self.runs_dir:
            raise _err("runs_dir", self.runs_dir, "a directory path")
        for sec, cls in _SECTIONS.items():
            if not isinstance(getattr(self, sec), cls):
                raise TypeError(
                    f"config section {sec} must be a {cls.__name__}, got {type(getattr(self, sec)).__name__}"
                )
        object.__setattr__(self, "optim", self.optim.resolved(self.policy.head))
        _check_fusion_image(self.policy_config.fusion.image_size, self.data.policy_image_size)

    @property
    def policy_config(self) -> PolicyConfig:
        """The `rgbs_jax.policy.PolicyConfig` of the policy section."""
        return self.policy.config

    # -- paths --------------------------------------------------------------------------------
    @property
    def run_dir(self) -> str:
        return os.path.join(self.runs_dir, self.name)

    @property
    def dataset_path(self) -> str:
        """`data.dataset`, or the default `<runs_dir>/data/<task>_<size>px[_<expert>].zarr`: the
        perfect-aim expert's keeps the name it had before the touch expert existed, the touch
        expert's ends in `_touch` (`_touch<share %>` for a noise share other than 0.5), so a
        cached dataset of the other expert is never reused (collection also checks the stored
        expert: `rgbs_jax.collect`)."""
        if self.data.dataset is not None:
            return self.data.dataset
        # MuJoCo C's demonstrations apart from Warp's (the Warp name is the one of older runs)
        physics = "_mujoco" if self.physics == "mujoco" else ""
        return os.path.join(
            self.runs_dir,
            "data",
            f"{self.task}_{self.data.image_size}px{physics}"
            f"{expert_suffix(self.expert, self.data.aim_noise_share)}.zarr",
        )

    @property
    def expert(self) -> str:
        """The expert kind collection really runs for this task ("touch" | "perfect")."""
        return effective_expert(self.task, self.data.expert)

    @property
    def num_demos(self) -> int:
        if self.data.num_demos is not None:
            return self.data.num_demos
        return get_task(self.task).num_demos

    # -- (de)serialization --------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The resolved config as JSON-able nested dicts (`from_dict` inverts it)."""
        out = {"format": CONFIG_FORMAT, **{k: getattr(self, k) for k in _TOP}}
        for sec in _SECTIONS:
            obj = getattr(self, sec)
            out[sec] = jsonable(obj.to_dict() if sec == "policy" else dataclasses.asdict(obj))
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrainConfig:
        """Validated config from nested dicts (unknown keys are refused, naming them)."""
        if not isinstance(d, Mapping):
            raise TypeError(f"config must be a mapping, got {type(d).__name__}")
        d = {k: v for k, v in d.items() if k != "format"}
        unknown = sorted(set(d) - set(_TOP) - set(_SECTIONS))
        if unknown:
            raise ValueError(f"unknown config field(s) {unknown}; known: {sorted(_TOP + tuple(_SECTIONS))}")
        kw = {k: d[k] for k in _TOP if k in d}
        for sec, sub_cls in _SECTIONS.items():
            sub = d.get(sec, {})
            if not isinstance(sub, Mapping):
                raise _err(sec, sub, "a table")
            names = set(_POLICY_FIELDS) if sec == "policy" else {f.name for f in dataclasses.fields(sub_cls)}
            bad = sorted(set(sub) - names)
            if bad:
                raise ValueError(
                    f"unknown config field(s) {[f'{sec}.{b}' for b in bad]}; known in [{sec}]: {sorted(names)}"
                )
            if sec == "policy":  # built from the data section's image size, once that is read
                _check_policy_layer(sub)
                kw[sec] = sub
                continue
            sub = {k: tuple(v) if isinstance(v, list) and k in ("shift", "conditions") else v for k, v in sub.items()}
            try:
                kw[sec] = sub_cls(**sub)
            except ValueError as e:
                msg = str(e)
                if sec == "saliency" and "config field" not in msg:
                    msg = f"config field saliency: {msg}"
                raise ValueError(msg) from None
        kw["policy"] = PolicySection.from_dict(kw["policy"], kw["data"].policy_image_size)
        return cls(**kw)


# ----------------------------------------------------------------------------- presets / layers


def resolve_stored(old: dict) -> dict:
    """A stored config as this version resolves it: fields added since it was written (e.g.
    the networks' `dtype`) get their defaults, so an older run still resumes, except
    `data.expert`, which a run stored before it existed resolves to "perfect" (the expert that
    collected its data; the default is now "touch"). A config this version cannot read is
    compared as it is (its fields are then reported as differences)."""
    if isinstance(old, Mapping) and isinstance(old.get("data"), Mapping) and "expert" not in old["data"]:
        old = {**old, "data": {**old["data"], "expert": "perfect"}}
    try:
        return TrainConfig.from_dict(old).to_dict()
    except (TypeError, ValueError):
        return old


def _with_effective_expert(d: dict) -> dict:
    """`d` with data.expert resolved for its task (a task without a touch expert runs "perfect")."""
    data = d.get("data")
    if not isinstance(data, Mapping) or data.get("expert") not in EXPERTS:
        return d
    task = d.get("task")
    kind = effective_expert(task, data["expert"]) if task in _TASK_REGISTRY else data["expert"]
    out = {**d, "data": {**data, "expert": kind}}
    if kind == "perfect":  # the noise share means nothing to the perfect-aim expert
        out["data"].pop("aim_noise_share", None)
    return out


def config_diffs(old: dict, new: dict) -> list[str]:
    """The fields of two config dicts that differ, other than eval, the train fields a resume may
    change, the VT-CLIP stage-1 fields of a fusion other than clip (a run stored before they
    existed resolves them to the class defaults, not its preset's) and the run's location (name,
    runs_dir: a run directory may be moved or copied and resumed there): what makes a stored run
    another experiment than `new`."""
    diffs = []
    old, new = _with_effective_expert(old), _with_effective_expert(new)
    free = {("train", "steps"), ("train", "open_loop_every"), ("train", "open_loop_windows"), ("train", "wandb")}
    if (new.get("policy") or {}).get("fusion") != "clip":  # VT-CLIP stage 1 runs for clip only
        free |= {("train", "clip_pretrain_steps"), ("train", "clip_pretrain_lr")}
    for sec in new:
        if sec in ("eval", "name", "runs_dir"):
            continue
        a, b = old.get(sec), new[sec]
        if isinstance(b, dict):
            for k in b:
                if (sec, k) in free:
                    continue
                if (a or {}).get(k) != b[k]:
                    diffs.append(f"{sec}.{k}: {(a or {}).get(k)!r} -> {b[k]!r}")
        elif a != b:
            diffs.append(f"{sec}: {a!r} -> {b!r}")
    return diffs


def default_physics() -> str:
    """The simulation backend of this machine: "mujoco" (MuJoCo C) on a CPU backend, "warp" on a
    GPU (`rgbs_jax.sim.cphysics.default_physics`, the env's own default)."""
    import jax  # pylint: disable=import-outside-toplevel

    return "mujoco" if jax.default_backend() == "cpu" else "warp"


@dataclasses.dataclass(frozen=True)
class PolicyPreset:
    """A preset's policy: its size and what it changes there.

    Attributes:
      size: "paper" | "tiny" (`PolicySection.size`).
      obs_horizon, action_horizon, n_action_steps: None: the size's values for the head.
      head_config: a config of the head (`rgbs_jax.models.heads.head_config`) whose fields that
        differ from its class's defaults replace the size's (its horizon is action_horizon's);
        None: the size's.
      fusion_config: a `rgbs_jax.models.fusion.FusionConfig` whose fields that differ from its
        class's defaults replace those of every fusion's config; None: the fusion's own.
    """

    size: str
    obs_horizon: int | None = None
    action_horizon: int | None = None
    n_action_steps: int | None = None
    head_config: HeadConfig | None = None
    fusion_config: FusionConfig | None = None

    def __post_init__(self):
        _choice("policy.size", self.size, SIZES)
        for f in ("obs_horizon", "action_horizon", "n_action_steps"):
            if getattr(self, f) is not None:
                _pos_int(f"policy.{f}", getattr(self, f))


@dataclasses.dataclass(frozen=True)
class Preset:
    """A named preset for one (task, head), typed: the section configs it puts under the file and
    --set layers (`get_preset`). It sets the fields that differ from their class's defaults
    (`layer`); the layers above may change any field, and a field none sets takes its default."""

    policy: PolicyPreset
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
    train: LoopConfig = dataclasses.field(default_factory=LoopConfig)
    eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)

    def layer(self) -> dict:
        """The fields this preset sets, as a nested-dict layer (policy.size always)."""
        out = {sec: _changed(getattr(self, sec)) for sec in ("policy", "data", "optim", "train", "eval")}
        out["policy"]["size"] = self.policy.size
        if self.policy.head_config is not None:
            out["policy"]["head_config"] = {
                k: v for k, v in _changed(self.policy.head_config).items() if k != "horizon"
            }
        if self.policy.fusion_config is not None:
            out["policy"]["fusion_config"] = _changed(self.policy.fusion_config)
        return jsonable({sec: fields for sec, fields in out.items() if fields})


def _changed(obj) -> dict:
    """The fields of a config dataclass whose values differ from their defaults."""
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if getattr(obj, f.name) != f.default}


def paper_preset(task: str, head: str) -> Preset:
    """Table 6 / App. E: 224 px, the paper's sizes (`policy.paper_config`), 120K steps of batch 64,
    all evaluation states; one of the demonstrations held out (diffusion_policy's val_ratio 0.02:
    one of 54 episodes)."""
    del task, head  # one recipe for every task and head
    return Preset(PolicyPreset("paper"), data=DataConfig(val_episodes=1), train=LoopConfig(open_loop_every=5000))


def cpu_preset(task: str, head: str) -> Preset:
    """The default job without a GPU: 64 px images, the `policy.tiny_config` policy (width-16
    GroupNorm ResNet) with, for DP, a U-Net (64, 128, 256), T_o 2 / horizon 16 / execute 8, x0
    ("sample") prediction and DDIM 10 at evaluation; 23 demonstrations (+1 held out), 2000 steps of
    batch 16 (a smaller U-Net and horizon stalled above the cube). Evaluation on all 49 states
    inside the demonstration range, normal and occluded. Every image encoder's spatial softmax
    reads the trunk's layer3 (a 4 x 4 map at 61 px, not layer4's saturated 2 x 2) and the observed
    joint angles get N(0, 0.1) noise in training (normalized units), so that the reach is steered
    by the image instead of continued from the joint angles. What each choice was measured against,
    and what the job costs: docs/findings.md#presets-and-constants-why-they-are-what-they-are.

    ACT and BC-MLP: lr 1e-3 with ACT's gradient clipped at 1 (at lr 1e-4 ACT spent its first steps
    on the KL term); BC-MLP predicts and executes chunks like ACT (16 / 8, hidden (256, 256)), as a
    one-step BC-MLP only matched repeating the previous action. Neither recipe works closed loop on
    the CPU yet (the same section of docs/findings.md).

    Tasks: the touch expert (data.expert) takes ~60 steps per correction on top of its ~200 on
    pick_place (up to 3 corrections: collection trims each episode after its end, so 450 only
    bounds simulation), and on rotate_cross ~135 steps for one approach and sweep, ~110 per
    re-sweep and ~40 per landing correction (~500 at most: 550). Evaluation is cut at 300 steps
    (pick_place), 350 (rotate_cross) and 200 (cube_push) for the job's time (the other presets
    run the task's own length, 450 on rotate_cross in the GPU preset).
    """
    from rgbs_jax.models import fusion, heads  # pylint: disable=import-outside-toplevel  (config imports no network)

    head_config = {
        "dp": heads.head_config("dp", down_dims=(64, 128, 256), prediction_type="sample"),
        "bc_mlp": heads.head_config("bc_mlp", hidden_dims=(256, 256)),
    }.get(head)
    collect_steps, eval_steps = {"pick_place": (450, 300), "rotate_cross": (550, 350)}.get(task, (None, 200))
    dp = head == "dp"
    return Preset(
        PolicyPreset(
            "tiny",
            action_horizon=16,
            n_action_steps=8,
            head_config=head_config,
            fusion_config=fusion.FusionConfig(last_stage="layer3"),
        ),
        data=DataConfig(
            num_demos=23,
            val_episodes=1,
            image_size=64,
            collect_worlds=12,
            collect_steps=collect_steps,
            proprio_noise=0.1,
        ),
        optim=OptimConfig(warmup_steps=100, ema_decay=0.999, lr=1e-3, grad_clip=1.0 if head == "act" else None),
        train=LoopConfig(
            steps=2000,
            batch_size=16,
            log_every=50,
            save_every=500,
            keep=2,
            open_loop_every=250,
            clip_pretrain_steps=500,
        ),
        eval=EvalConfig(
            episodes=49,
            states="demo_range",
            steps=eval_steps,
            videos=1,
            video_every=3,
            sampler="ddim" if dp else None,
            num_inference_steps=10 if dp else None,
        ),
    )


def gpu_preset(task: str, head: str) -> Preset:
    """One short GPU run meant to fit 9 minutes, collection, MuJoCo Warp's first kernel compilation,
    training and evaluation included. Deviations from Table 6 (`paper_config`), each for time:
    96 px images instead of 224; U-Net (256, 512, 1024) instead of (512, 1024, 2048); T_o 2 /
    horizon 16 / execute 8 instead of 5 / 24 / 16; DDIM 10 at evaluation instead of DDPM 100; 5000
    training steps, not 120K. One deviation for success, not time: 100 demonstrations (plus one
    held out) instead of the task's paper count (53 for pick_place). Its time and success, and the
    runs behind each choice: docs/findings.md#presets-and-constants-why-they-are-what-they-are.

    ACT and BC-MLP (T_o 1): the CPU preset's recipes scaled, NOT measured on a GPU yet: lr 3e-4
    (DP's here; 1e-3 is too much for the 512-wide post-norm transformer) with the gradient clipped
    at 1 for ACT; BC-MLP with chunks of 16, executing 8 (docs/findings.md, "ACT and BC-MLP").

    Tasks: collection bounded as in the CPU preset (the touch expert's corrections and
    re-sweeps); 450 steps of evaluation on rotate_cross (the paper's ~440 frames).
    """
    from rgbs_jax.models import heads  # pylint: disable=import-outside-toplevel  (config imports no network)

    dp = head == "dp"
    head_config = heads.head_config("dp", down_dims=(256, 512, 1024), prediction_type="sample") if dp else None
    return Preset(
        PolicyPreset("paper", obs_horizon=2 if dp else 1, action_horizon=16, n_action_steps=8, head_config=head_config),
        data=DataConfig(
            num_demos=100,
            val_episodes=1,
            image_size=96,
            collect_worlds=101,
            collect_steps={"pick_place": 450, "rotate_cross": 550}.get(task),
        ),
        optim=OptimConfig(lr=3e-4, grad_clip=1.0 if head == "act" else None),
        train=LoopConfig(
            steps=5000,
            batch_size=64,
            log_every=100,
            save_every=1000,
            keep=2,
            open_loop_every=500,
            eval_every=2500,
            clip_pretrain_steps=1000,
        ),
        eval=EvalConfig(
            steps=450 if task == "rotate_cross" else None,
            sampler="ddim" if dp else None,
            num_inference_steps=10 if dp else None,
        ),
    )


# The presets by name (`PRESETS`): (task, head) -> Preset.
PRESET_REGISTRY = {"paper": paper_preset, "gpu": gpu_preset, "cpu": cpu_preset}


def get_preset(preset: str, task: str = "pick_place", head: str = "dp") -> Preset:
    """The named preset for (task, head); an unknown name raises ValueError naming it."""
    _choice("preset", preset, PRESETS)
    return PRESET_REGISTRY[preset](task, head)


def preset_dict(preset: str, task: str = "pick_place", head: str = "dp", fusion: str = "rgbs") -> dict:
    """The preset's layer (nested dict) for (task, head, fusion): `get_preset(...).layer()` with
    the run's name, the preset, task, head and fusion, and the machine's simulation backend
    (`default_physics`) as `physics`."""
    layer = get_preset(preset, task, head).layer()
    suffix = "" if preset == "paper" else f"_{preset}"
    base = {
        "name": f"{task}_{head}_{fusion}{suffix}",
        "preset": preset,
        "task": task,
        "physics": default_physics(),
        "policy": {"head": head, "fusion": fusion},
    }
    return merge(base, layer)


def merge(base: Mapping, over: Mapping) -> dict:
    """Recursive dict merge (tables merge, other values replace)."""
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) and k not in ("head_config", "fusion_config"):
            out[k] = merge(out[k], v)
        elif isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = {**out[k], **v}
        else:
            out[k] = copy.deepcopy(v)
    return out


def read_file(path: str | os.PathLike) -> dict:
    """A config layer from a .toml or .json file."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"config file {path!r} does not exist")
    with open(path, "rb") as f:
        if path.endswith(".toml"):
            try:
                return tomllib.load(f)
            except tomllib.TOMLDecodeError as e:
                raise ValueError(f"config file {path}: {e}") from None
        if path.endswith(".json"):
            return json.load(f)
    raise ValueError(f"config file must end in .toml or .json, got {path!r}")


def parse_value(text: str):
    """A --set value: JSON (numbers, true/false, null, lists, quoted strings) or a bare string."""
    low = text.strip()
    if low in ("None", "none"):
        return None
    if low in ("True", "False"):
        return low == "True"
    try:
        return json.loads(low)
    except json.JSONDecodeError:
        return text


def parse_sets(items: Sequence[str]) -> dict:
    """["policy.head=act", "train.steps=10"] -> nested dict layer."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set needs KEY=VALUE (e.g. train.steps=1000), got {item!r}")
        key, value = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ValueError(f"--set key must be dotted field names, got {key!r}")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"--set {key!r} conflicts with an earlier --set of {p!r}")
        node[parts[-1]] = parse_value(value)
    return out


def load_config(
    preset: str | None = None,
    file: str | os.PathLike | None = None,
    sets: Sequence[str] = (),
    default_preset: str = "paper",
) -> TrainConfig:
    """preset <- file <- --set overrides, validated.

    The preset, task, head and fusion of the preset layer are taken from the layers above it when
    they name them (so `--set policy.head=act` gets the ACT preset of the same size).
    """
    file_layer = read_file(file) if file is not None else {}
    set_layer = parse_sets(sets)
    top = merge(file_layer, set_layer)
    preset = preset or top.get("preset") or default_preset
    pol = top.get("policy", {}) if isinstance(top.get("policy", {}), Mapping) else {}
    base = preset_dict(preset, top.get("task", "pick_place"), pol.get("head", "dp"), pol.get("fusion", "rgbs"))
    layers = merge(merge(base, file_layer), set_layer)
    layers["preset"] = preset
    return TrainConfig.from_dict(layers)
