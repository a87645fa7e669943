"""`python -m rgbs_jax.pretrain`: an in-domain pretrained RGB ResNet-18 trunk, made here.

The paper starts its encoder from ImageNet weights (Sec. 3.3): the zero-initialized saliency
weights of the RGB-S stem then sit under a network whose gradients already mean something
(ControlNet's zero convolution). ImageNet weights cannot be fetched on this project's machines
(no reachable package ships ResNet-18 weights inside its wheel), so this job stands in for them:
it trains the same trunk (`rgbs_jax.models.resnet.ResNet18`, RGB channels only, the width and
normalization of a preset's fusion) on simulator frames with labels the simulator gives for free.

Data (`render_frames`): for each of the three tasks, random scenes: the object anywhere in 1.5x
its demonstration rectangle with a random yaw (the cross at a random hinge angle), the arm at a
random offset from its home pose, the fingers uniform in their joint ranges, random light
intensities and directions, random object / table / floor colours. Each scene is rendered in both
cameras by MuJoCo C's OpenGL renderer through EGL (headless; about 60 frames/s at 64 px on the
2-core CPU, against a few for MuJoCo Warp's ray tracer), without shadows as the env's renderer.
Labels: the pixel positions, in each camera, of the object's centre, the four fingertips and the
palm centre (`KEYPOINT_NAMES`), projected with the env's own K, R, t (`Env.camera_params`), and
whether each lies inside the image.

Training (`pretrain`): the trunk plus a small head (flatten -> Dense 256 -> ReLU -> Dense 2P)
regresses the keypoints, in coordinates scaled to [-1, 1], on random crops of the policy's size
(`data.crop_ratio` 0.95, as the policy sees its images); masked MSE over the in-image points;
Adam. Reported: the held-out (scenes of other seeds) mean keypoint error in pixels against the
mean predictor's (the per-keypoint, per-camera mean of the training labels).

Checkpoint (`save_trunk` / `load_trunk`): a directory

    <out>/trunk.safetensors   the trunk's variables, keys "<collection>/<module path>/<leaf>"
    <out>/config.json         {"format", "trunk": {width, norm, in_channels}, "pretrain": the
                               PretrainConfig, "result": held-out errors, timings}
    <out>/checksums.json      sha256 of both (rgbs_jax.checkpoint.write_checksums / verify)

written into `<out>.tmp` and renamed when complete (a killed job leaves no half checkpoint).
`policy.fusion_config.rgb_init = "pretrained:<out>"` grafts it into every trunk of a fusion
(`rgbs_jax.models.fusion.init_fusion`).

CLI::

    python -m rgbs_jax.pretrain --preset cpu            # -> runs/pretrained/trunk_w16_group_64px
    python -m rgbs_jax.pretrain --image-size 96 --width 64 --scenes 2000 --steps 6000 --out DIR
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from envs.robot import constants as rc
from envs.tasks import TASKS, get_task

FORMAT = 1  # of a trunk checkpoint directory (config.json's "format")
TRUNK_FILE = "trunk.safetensors"
CONFIG_FILE = "config.json"
# What the labels are, per camera: the object's centre, the four fingertips, the palm centre.
KEYPOINT_NAMES = ("object",) + tuple(f"{t}_tip" for t in rc.TIP_NAMES) + (rc.PALM_SITE,)
DEFAULT_TASKS = ("pick_place", "cube_push", "rotate_cross")
# Range (rad) of the arm's random offset from ARM_HOME, per joint (low, high): the palm moves over
# the workspace (about +-12 cm sideways) and from 42 cm above the table down to it (joint2 +0.6),
# mostly in view of both cameras.
ARM_OFFSET_LOW = (-0.35, -0.15, -0.25, -0.4, -0.3, -0.6)
ARM_OFFSET_HIGH = (0.35, 0.6, 0.25, 0.4, 0.3, 0.6)


@dataclasses.dataclass(frozen=True)
class PretrainConfig:
    """What `python -m rgbs_jax.pretrain` renders and trains (every field goes into config.json).

    Attributes:
      image_size: rendered side (px): the preset's `data.image_size` (64 CPU, 96 GPU, 224 paper).
      crop_ratio: training crops of `round(crop_ratio * image_size)` px (the policy's crop).
      width, norm: the trunk's ResNet base width and normalization; equal to the fusion's
        `resnet_width` / `norm` that will load it. "group" only: `ResNet18`'s BatchNorm runs with
        frozen statistics, so a trunk trained here would have none to freeze.
      tasks: the scenes' tasks; scenes: random scenes per task (each gives one frame per camera).
      held_out: fraction of each task's scenes kept out of training (the reported error's).
      steps, batch_size, lr: Adam on the masked keypoint MSE.
      seed: scenes, crops and init.
    """

    image_size: int = 64
    crop_ratio: float = 0.95
    width: int = 16
    norm: str = "group"
    tasks: tuple[str, ...] = DEFAULT_TASKS
    scenes: int = 1000
    held_out: float = 0.1
    steps: int = 3000
    batch_size: int = 32
    lr: float = 1e-3
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "tasks", tuple(self.tasks))
        for f in ("image_size", "width", "scenes", "steps", "batch_size"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"PretrainConfig.{f} must be a positive int, got {v!r}")
        if self.image_size < 33:
            raise ValueError(
                f"PretrainConfig.image_size must be >= 33 (the trunk's map needs 2 cells), got {self.image_size!r}"
            )
        if self.width % 16:
            raise ValueError(f"PretrainConfig.width must be a multiple of 16, got {self.width!r}")
        if self.norm != "group":
            raise ValueError(
                f"PretrainConfig.norm must be 'group' (ResNet18's BatchNorm is frozen, "
                f"it cannot learn statistics), got {self.norm!r}"
            )
        if not self.tasks or any(t not in TASKS for t in self.tasks):
            raise ValueError(
                f"PretrainConfig.tasks must be a non-empty subset of {sorted(TASKS)}, got {list(self.tasks)}"
            )
        if not (isinstance(self.crop_ratio, (int, float)) and 0.5 <= self.crop_ratio <= 1):
            raise ValueError(f"PretrainConfig.crop_ratio must be in [0.5, 1], got {self.crop_ratio!r}")
        if not (isinstance(self.held_out, (int, float)) and 0 < self.held_out < 1):
            raise ValueError(f"PretrainConfig.held_out must be in (0, 1), got {self.held_out!r}")
        if not (isinstance(self.lr, (int, float)) and self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"PretrainConfig.lr must be a finite number > 0, got {self.lr!r}")
        if self.scenes * self.held_out < 1:
            raise ValueError(f"PretrainConfig.held_out={self.held_out} of scenes={self.scenes} keeps no held-out scene")

    @property
    def crop_size(self) -> int:
        return max(33, int(round(self.crop_ratio * self.image_size)))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["tasks"] = list(self.tasks)
        return d


# The presets' trunks: (image size, width, norm) of each preset's fusion.
PRESET_TRUNKS = {
    "cpu": dict(image_size=64, width=16),
    "gpu": dict(image_size=96, width=64),
    "paper": dict(image_size=224, width=64),
}


def default_trunk_dir(runs_dir: str, image_size: int, width: int, norm: str = "group") -> str:
    """Where `python -m rgbs_jax.pretrain` puts a trunk by default: under `<runs_dir>/pretrained/`."""
    return os.path.join(runs_dir, "pretrained", f"trunk_w{width}_{norm}_{image_size}px")


# ----------------------------------------------------------------------------- rendering


def _use_egl() -> None:
    """Makes `mujoco.Renderer` use EGL (headless OpenGL) unless MUJOCO_GL chose a backend.

    MuJoCo picks its GL backend when `mujoco` is first imported (MUJOCO_GL, default GLFW, which
    needs a display); the package imports mujoco long before this job renders, so the backend is
    replaced here instead of through the environment variable.
    """
    if os.environ.get("MUJOCO_GL"):
        return
    from mujoco.rendering.classic import gl_context  # pylint: disable=import-outside-toplevel

    try:
        from mujoco.egl import GLContext  # pylint: disable=import-outside-toplevel
    except (ImportError, RuntimeError) as e:
        raise RuntimeError(
            f"headless rendering needs EGL (libEGL and PyOpenGL): {e}; or set "
            f"MUJOCO_GL to a working backend (egl, osmesa, glfw)"
        ) from None
    gl_context.GLContext = GLContext


def _random_scene(task_name: str, mj_model, data, rng: np.random.Generator, base: dict) -> None:
    """Writes one random scene of `task_name` into `data` (and randomizes `mj_model`'s looks)."""
    import mujoco  # pylint: disable=import-outside-toplevel

    from rgbs_jax.sim import model as model_lib  # pylint: disable=import-outside-toplevel

    task = get_task(task_name)
    lo, hi = np.asarray(task.demo_low), np.asarray(task.demo_high)
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * 1.5
    init = rng.uniform(centre - half, centre + half).astype(np.float32)
    qpos = model_lib.home_qpos(mj_model).astype(np.float64)
    mocap = np.array([mj_model.body_pos[b] for b in np.flatnonzero(mj_model.body_mocapid >= 0)], np.float64).reshape(
        -1, 3
    )
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    q, m = task.place(jnp.asarray(qpos, jnp.float32), jnp.asarray(mocap, jnp.float32), jnp.asarray(init))
    qpos, mocap = np.asarray(q, np.float64), np.asarray(m, np.float64)
    obj_jnt = [j for j in range(mj_model.njnt) if mj_model.jnt_bodyid[j] == base["object_id"]]
    for j in obj_jnt:
        adr = mj_model.jnt_qposadr[j]
        if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            yaw = rng.uniform(-np.pi, np.pi)
            qpos[adr + 3 : adr + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        elif mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE:
            qpos[adr] = rng.uniform(-np.pi / 4, np.pi / 2)
    arm = np.asarray(rc.ARM_HOME) + rng.uniform(ARM_OFFSET_LOW, ARM_OFFSET_HIGH)
    rng_lo, rng_hi = base["hand_range"][:, 0], base["hand_range"][:, 1]
    hand = rng.uniform(rng_lo, rng_hi) * (rng.uniform() < 0.8)  # 20 %: the open home hand
    qpos[: rc.NUM_ARM_JOINTS] = arm
    qpos[rc.NUM_ARM_JOINTS : rc.NUM_JOINTS] = hand
    data.qpos[:] = qpos
    if mocap.size:
        data.mocap_pos[:] = mocap
    # Looks: lights, headlight, object / table / floor colours (the robot's stay as they are).
    mj_model.light_diffuse[:] = base["light_diffuse"] * rng.uniform(0.5, 1.5, (mj_model.nlight, 1))
    d = base["light_dir"] + rng.normal(0, 0.25, base["light_dir"].shape)
    mj_model.light_dir[:] = d / np.linalg.norm(d, axis=1, keepdims=True)
    mj_model.vis.headlight.ambient[:] = base["ambient"] * rng.uniform(0.6, 1.4)
    mj_model.vis.headlight.diffuse[:] = base["head_diffuse"] * rng.uniform(0.6, 1.4)
    for g in base["object_geoms"]:
        mj_model.geom_rgba[g, :3] = rng.uniform(0.05, 0.95, 3)
    for g in base["scene_geoms"]:
        mj_model.geom_rgba[g, :3] = np.clip(base["geom_rgba"][g, :3] + rng.normal(0, 0.08, 3), 0, 1)
    mujoco.mj_forward(mj_model, data)


def render_frames(task_name: str, n_scenes: int, image_size: int, seed: int, progress=None):
    """`n_scenes` random scenes of one task, rendered in both cameras, with keypoint labels.

    Returns:
      rgb: (n, 2, S, S, 3) uint8; uv: (n, 2, P, 2) float32 pixel coordinates (u column, v row,
      pixel centres at integers) of `KEYPOINT_NAMES`; inside: (n, 2, P) bool, in the image and in
      front of the camera.
    """
    import mujoco  # pylint: disable=import-outside-toplevel

    from rgbs_jax.saliency.camera import mujoco_camera_params  # pylint: disable=import-outside-toplevel
    from rgbs_jax.sim import model as model_lib  # pylint: disable=import-outside-toplevel

    task = get_task(task_name)
    mj_model = model_lib.load_model(task)
    data = mujoco.MjData(mj_model)
    mujoco.mj_forward(mj_model, data)
    cams = mujoco_camera_params(
        data.cam_xpos.copy(), data.cam_xmat.copy(), mj_model.cam_fovy.copy(), width=image_size, height=image_size
    )
    K, R, t = (np.asarray(a, np.float64) for a in cams)
    object_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, task.object_body)
    robot_root = mj_model.jnt_bodyid[mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, rc.JOINT_NAMES[0])]

    def descends(b, root):
        while b > 0:
            if b == root:
                return True
            b = mj_model.body_parentid[b]
        return False

    object_geoms = [g for g in range(mj_model.ngeom) if descends(mj_model.geom_bodyid[g], object_id)]
    robot_geoms = {g for g in range(mj_model.ngeom) if descends(mj_model.geom_bodyid[g], robot_root)}
    scene_geoms = [
        g
        for g in range(mj_model.ngeom)
        if g not in robot_geoms and g not in object_geoms and mj_model.geom_matid[g] < 0
    ]
    base = dict(
        object_id=object_id,
        object_geoms=object_geoms,
        scene_geoms=scene_geoms,
        geom_rgba=mj_model.geom_rgba.copy(),
        light_diffuse=mj_model.light_diffuse.copy(),
        light_dir=mj_model.light_dir.copy(),
        ambient=mj_model.vis.headlight.ambient.copy(),
        head_diffuse=mj_model.vis.headlight.diffuse.copy(),
        hand_range=np.asarray(mj_model.jnt_range[rc.NUM_ARM_JOINTS : rc.NUM_JOINTS], np.float64),
    )
    site_ids = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, s) for s in rc.FINGERTIP_SITES + (rc.PALM_SITE,)]
    _use_egl()
    renderer = mujoco.Renderer(mj_model, image_size, image_size)
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0  # the env's renderer has no shadows
    rng = np.random.default_rng([seed, sorted(TASKS).index(task_name)])
    ncam = len(rc.CAMERA_NAMES)
    rgb = np.zeros((n_scenes, ncam, image_size, image_size, 3), np.uint8)
    uv = np.zeros((n_scenes, ncam, len(KEYPOINT_NAMES), 2), np.float32)
    inside = np.zeros((n_scenes, ncam, len(KEYPOINT_NAMES)), bool)
    try:
        for i in range(n_scenes):
            _random_scene(task_name, mj_model, data, rng, base)
            pts = np.concatenate([data.xpos[object_id][None], data.site_xpos[site_ids]])  # (P, 3)
            for c in range(ncam):
                renderer.update_scene(data, camera=c)
                rgb[i, c] = renderer.render()
                x = pts @ R[c].T + t[c]
                z = np.where(x[:, 2] > 1e-6, x[:, 2], 1.0)
                u = K[c, 0, 0] * x[:, 0] / z + K[c, 0, 2]
                v = K[c, 1, 1] * x[:, 1] / z + K[c, 1, 2]
                uv[i, c] = np.stack([u, v], -1)
                inside[i, c] = (
                    (x[:, 2] > 1e-6) & (u >= -0.5) & (u < image_size - 0.5) & (v >= -0.5) & (v < image_size - 0.5)
                )
            if progress is not None:
                progress.update(1)
    finally:
        renderer.close()
    return rgb, uv, inside


def make_dataset(cfg: PretrainConfig, progress: bool = True) -> dict[str, np.ndarray]:
    """Renders `cfg.scenes` scenes of every task of `cfg` (see `render_frames`); adds `task`
    (n,) int (index into cfg.tasks) and `held_out` (n,) bool (the last held_out share per task)."""
    bar = None
    if progress:
        from tqdm import tqdm  # pylint: disable=import-outside-toplevel

        bar = tqdm(total=cfg.scenes * len(cfg.tasks), unit="scene", desc="render", file=sys.stderr, dynamic_ncols=True)
    parts = []
    try:
        for k, name in enumerate(cfg.tasks):
            rgb, uv, inside = render_frames(name, cfg.scenes, cfg.image_size, cfg.seed, bar)
            n_hold = max(1, int(round(cfg.held_out * cfg.scenes)))
            held = np.zeros(cfg.scenes, bool)
            held[-n_hold:] = True
            parts.append(dict(rgb=rgb, uv=uv, inside=inside, task=np.full(cfg.scenes, k, np.int32), held_out=held))
    finally:
        if bar is not None:
            bar.close()
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def _data_key(cfg: PretrainConfig) -> str:
    return json.dumps(
        {
            "image_size": cfg.image_size,
            "tasks": list(cfg.tasks),
            "scenes": cfg.scenes,
            "held_out": cfg.held_out,
            "seed": cfg.seed,
        },
        sort_keys=True,
    )


def load_or_make_dataset(
    cfg: PretrainConfig, cache: str | os.PathLike | None, progress: bool = True
) -> dict[str, np.ndarray]:
    """`make_dataset(cfg)`, read from the `.npz` `cache` when it holds the same frames (same image
    size, tasks, scenes, held-out share and seed), else rendered and written there (atomically)."""
    if cache is not None and os.path.isfile(cache):
        with np.load(cache, allow_pickle=False) as z:
            if str(z["key"]) == _data_key(cfg):
                return {k: z[k] for k in z.files if k != "key"}
        print(f"{cache} holds other frames; rendering anew", file=sys.stderr)
    data = make_dataset(cfg, progress)
    if cache is not None:
        tmp = f"{cache}.tmp.npz"
        os.makedirs(os.path.dirname(os.path.abspath(cache)), exist_ok=True)
        np.savez(tmp, key=np.asarray(_data_key(cfg)), **data)
        os.replace(tmp, cache)
    return data


# ----------------------------------------------------------------------------- model and training


def _keypoint_model(cfg: PretrainConfig):
    import flax.linen as nn  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    from rgbs_jax.models.encoder import normalize_rgb  # pylint: disable=import-outside-toplevel
    from rgbs_jax.models.resnet import ResNet18  # pylint: disable=import-outside-toplevel

    n_points = len(KEYPOINT_NAMES)

    class KeypointNet(nn.Module):
        """(N, H, W, 3) RGB in [0, 1] -> (N, P, 2) keypoints in [-1, 1]: trunk, flatten, MLP."""

        @nn.compact
        def __call__(self, rgb):
            h = ResNet18(in_channels=3, norm=cfg.norm, width=cfg.width, name="trunk")(normalize_rgb(rgb))
            h = h.reshape(h.shape[0], -1)
            h = nn.relu(nn.Dense(256, name="hidden")(h))
            return nn.Dense(2 * n_points, name="out")(h).reshape(-1, n_points, 2).astype(jnp.float32)

    return KeypointNet()


def _to_unit(uv, size: int):
    """Pixel coordinates (centres at integers) of a `size` image -> [-1, 1] (edges at +-1)."""
    return (uv + 0.5) / size * 2.0 - 1.0


def pretrain(
    cfg: PretrainConfig,
    data: Mapping[str, np.ndarray] | None = None,
    progress: bool = True,
    log_every: int = 100,
    max_seconds: float | None = None,
) -> tuple[dict, dict]:
    """Trains the trunk on `data` (default: `make_dataset(cfg)`); returns (trunk variables, result).

    `result`: held-out mean keypoint error (px of the rendered image) of the trained model and of
    the mean predictor, per keypoint too, the training curve, the steps trained ("steps_trained":
    `cfg.steps`, or fewer when `max_seconds` of training (compilation included) ran out first;
    "stopped_by_time" says which) and the time spent.
    """
    import jax  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel
    import optax  # pylint: disable=import-outside-toplevel

    if max_seconds is not None and not max_seconds > 0:
        raise ValueError(f"max_seconds must be > 0 or None, got {max_seconds!r}")
    t_start = time.time()
    if data is None:
        data = make_dataset(cfg, progress)
    t_data = time.time() - t_start
    size, crop = cfg.image_size, cfg.crop_size
    ncam = data["rgb"].shape[1]
    # Every camera view is one sample.
    rgb = data["rgb"].reshape((-1,) + data["rgb"].shape[2:])
    uv = data["uv"].reshape((-1,) + data["uv"].shape[2:])
    inside = data["inside"].reshape((-1,) + data["inside"].shape[2:])
    cam = np.tile(np.arange(ncam), len(data["rgb"]))
    held = np.repeat(data["held_out"], ncam)
    tr, te = np.flatnonzero(~held), np.flatnonzero(held)
    if tr.size == 0 or te.size == 0:
        raise ValueError(f"pretraining needs training and held-out scenes; got {tr.size} and {te.size} views")
    # The mean predictor: per camera and keypoint, the mean of the training labels (centre crop).
    off_c = (size - crop) // 2
    mean_uv = np.stack(
        [
            np.nanmean(np.where(inside[tr][cam[tr] == c][..., None], uv[tr][cam[tr] == c], np.nan), axis=0)
            for c in range(ncam)
        ]
    )  # (C, P, 2)
    mean_uv = np.nan_to_num(mean_uv, nan=(size - 1) / 2)

    model = _keypoint_model(cfg)
    key = jax.random.PRNGKey(cfg.seed)
    variables = model.init(key, jnp.zeros((1, crop, crop, 3), jnp.float32))
    params = variables["params"]
    tx = optax.adam(cfg.lr)
    opt = tx.init(params)
    rgb_dev = jnp.asarray(rgb)
    uv_dev, inside_dev = jnp.asarray(uv), jnp.asarray(inside)
    tr_dev = jnp.asarray(tr)

    def crop_batch(idx, offsets):
        def one(i, o):
            img = jax.lax.dynamic_slice(rgb_dev[i], (o[1], o[0], 0), (crop, crop, 3))
            p = uv_dev[i] - o.astype(jnp.float32)
            ok = inside_dev[i] & (p[:, 0] >= -0.5) & (p[:, 0] < crop - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] < crop - 0.5)
            return img.astype(jnp.float32) / 255.0, _to_unit(p, crop), ok

        return jax.vmap(one)(idx, offsets)

    def loss_fn(p, img, target, ok):
        pred = model.apply({"params": p}, img)
        err = jnp.sum((pred - target) ** 2, -1)
        return jnp.sum(jnp.where(ok, err, 0.0)) / jnp.maximum(jnp.sum(ok), 1)

    @jax.jit
    def step(p, o, k):
        k1, k2 = jax.random.split(k)
        idx = tr_dev[jax.random.randint(k1, (cfg.batch_size,), 0, tr_dev.shape[0])]
        offsets = jax.random.randint(k2, (cfg.batch_size, 2), 0, size - crop + 1)
        img, target, ok = crop_batch(idx, offsets)
        loss, g = jax.value_and_grad(loss_fn)(p, img, target, ok)
        u, o = tx.update(g, o, p)
        return optax.apply_updates(p, u), o, loss

    @jax.jit
    def predict(p, idx):
        offsets = jnp.full((idx.shape[0], 2), off_c, jnp.int32)
        img, _, _ = crop_batch(idx, offsets)
        return (model.apply({"params": p}, img) + 1.0) / 2.0 * crop - 0.5 + off_c  # px of the full image

    bar = None
    if progress:
        from tqdm import tqdm  # pylint: disable=import-outside-toplevel

        bar = tqdm(total=cfg.steps, unit="step", desc="pretrain", file=sys.stderr, dynamic_ncols=True)
    curve, t_train, done, stopped = [], time.time(), 0, False
    try:
        for i in range(cfg.steps):
            params, opt, loss = step(params, opt, jax.random.fold_in(key, i + 1))
            done = i + 1
            stopped = max_seconds is not None and time.time() - t_train > max_seconds and done < cfg.steps
            if i == 0 or (i + 1) % log_every == 0 or i + 1 == cfg.steps or stopped:
                lv = float(loss)
                if not math.isfinite(lv):
                    raise FloatingPointError(f"pretraining loss became {lv} at step {i + 1}; lower --lr (now {cfg.lr})")
                curve.append((i + 1, lv))
                if bar is not None:
                    bar.set_postfix(loss=f"{lv:.4f}")
            if bar is not None:
                bar.update(1)
            if stopped:
                break
    finally:
        if bar is not None:
            bar.close()
    t_train = time.time() - t_train

    def errors(idx):
        preds = np.concatenate(
            [np.asarray(predict(params, jnp.asarray(idx[a : a + 256]))) for a in range(0, len(idx), 256)]
        )
        ok = inside[idx]
        # Only points inside the evaluation's centre crop count (the model cannot see the others).
        inc = (uv[idx] - off_c >= -0.5) & (uv[idx] - off_c < crop - 0.5)
        ok = ok & inc.all(-1)
        e_model = np.linalg.norm(preds - uv[idx], axis=-1)
        e_mean = np.linalg.norm(mean_uv[cam[idx]] - uv[idx], axis=-1)
        per = {
            name: (float(e_model[:, k][ok[:, k]].mean()), float(e_mean[:, k][ok[:, k]].mean()))
            for k, name in enumerate(KEYPOINT_NAMES)
            if ok[:, k].any()
        }
        return float(e_model[ok].mean()), float(e_mean[ok].mean()), per, int(ok.sum())

    e_te, m_te, per_te, n_te = errors(te)
    e_tr, m_tr, _, _ = errors(tr[: len(te)])
    result = dict(
        heldout_px=e_te,
        heldout_mean_predictor_px=m_te,
        heldout_points=n_te,
        heldout_per_keypoint_px={k: {"model": a, "mean_predictor": b} for k, (a, b) in per_te.items()},
        train_px=e_tr,
        train_mean_predictor_px=m_tr,
        train_views=int(tr.size),
        heldout_views=int(te.size),
        curve=curve,
        steps_trained=done,
        stopped_by_time=bool(stopped),
        seconds_render=round(t_data, 1),
        seconds_train=round(t_train, 1),
    )
    return {"params": {"trunk": params["trunk"]}}, result


# ----------------------------------------------------------------------------- checkpoint


def _flatten(tree: Mapping, prefix: str = "") -> dict[str, np.ndarray]:
    out = {}
    for k, v in tree.items():
        name = f"{prefix}/{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(_flatten(v, name))
        else:
            out[name] = np.asarray(v, np.float32)
    return out


def _unflatten(flat: Mapping[str, np.ndarray]) -> dict:
    out: dict = {}
    for name, v in flat.items():
        node = out
        parts = name.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return out


def save_trunk(
    out_dir: str | os.PathLike, trunk_variables: Mapping, cfg: PretrainConfig, result: Mapping | None = None
) -> Path:
    """Writes a trunk checkpoint directory (module docstring) atomically; returns its path.

    `trunk_variables`: `{"params": {"trunk": ...}}` (and `"batch_stats"` for a BatchNorm trunk),
    as `pretrain` returns it; the `trunk` level is dropped on disk.
    """
    from rgbs_jax import checkpoint  # pylint: disable=import-outside-toplevel
    from rgbs_jax.models.convert import save_safetensors  # pylint: disable=import-outside-toplevel

    out = Path(out_dir).absolute()
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    flat = {}
    for col, tree in trunk_variables.items():
        if "trunk" not in tree:
            raise ValueError(f"trunk variables' {col!r} collection has no 'trunk' entry: {sorted(tree)}")
        flat.update(_flatten(tree["trunk"], col))
    save_safetensors(tmp / TRUNK_FILE, flat, metadata={"format": str(FORMAT)})
    meta = {
        "format": FORMAT,
        "keypoints": list(KEYPOINT_NAMES),
        "trunk": {"width": cfg.width, "norm": cfg.norm, "in_channels": 3},
        "pretrain": cfg.to_dict(),
        "result": dict(result or {}),
    }
    checkpoint.write_json_atomic(tmp / CONFIG_FILE, meta)
    checkpoint.write_checksums(tmp)
    if out.exists():
        old = out.with_name(out.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old)
    else:
        os.replace(tmp, out)
    return out


def read_trunk_config(path: str | os.PathLike) -> dict:
    """config.json of a trunk checkpoint directory (no checksum check)."""
    p = Path(path) / CONFIG_FILE
    if not p.is_file():
        raise FileNotFoundError(
            f"{path} is not a pretrained trunk directory (no {CONFIG_FILE}); make "
            f"one with `python -m rgbs_jax.pretrain --out {path}`"
        )
    meta = json.loads(p.read_text())
    if meta.get("format") != FORMAT:
        from rgbs_jax.checkpoint import CheckpointError  # pylint: disable=import-outside-toplevel

        raise CheckpointError(f"{p}: format={meta.get('format')!r}; this code reads {FORMAT}")
    return meta


def load_trunk(path: str | os.PathLike) -> tuple[dict, dict]:
    """(variables of `ResNet18` ({"params": ...}), config.json) of a trunk checkpoint directory,
    checked against its checksums.json first (`rgbs_jax.checkpoint.verify`: a damaged file is
    refused with a CheckpointError naming it)."""
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    from rgbs_jax import checkpoint  # pylint: disable=import-outside-toplevel
    from rgbs_jax.models.convert import load_safetensors  # pylint: disable=import-outside-toplevel

    path = Path(path)
    meta = read_trunk_config(path)
    if not checkpoint.verify(path):
        raise checkpoint.CheckpointError(f"pretrained trunk {path} has no {checkpoint.CHECKSUMS}")
    tree = _unflatten(load_safetensors(path / TRUNK_FILE))
    return {col: _tree_map(jnp.asarray, t) for col, t in tree.items()}, meta


def _tree_map(fn, tree):
    return {k: _tree_map(fn, v) if isinstance(v, Mapping) else fn(v) for k, v in tree.items()}


def ensure_rgb_init(cfg) -> str | None:
    """The trunk directory a training job's `policy.fusion_config.rgb_init` names, made first when
    it is missing and is this job's default trunk (`default_trunk_dir(runs_dir, data.image_size,
    resnet_width)`: `PretrainConfig` defaults at the job's image size and trunk width, with a
    progress bar; its time on the CPU is in docs/findings.md, "Presets and constants").
    Another missing path raises FileNotFoundError with the command that makes it. None for
    rgb_init "random" or a torchvision file (`init_fusion` reads those).

    Args:
      cfg: a `rgbs_jax.config.TrainConfig`.
    """
    from rgbs_jax.models.fusion import rgb_init_path  # pylint: disable=import-outside-toplevel

    fusion = cfg.policy_config.fusion
    path = None if fusion is None else rgb_init_path(fusion)
    if path is None or os.path.isfile(path):
        return None
    if os.path.isdir(path):
        return path
    size, width = cfg.data.image_size, fusion.resnet_width
    default = default_trunk_dir(cfg.runs_dir, size, width, fusion.norm)
    if os.path.abspath(path) != os.path.abspath(default) or fusion.norm != "group":
        raise FileNotFoundError(
            f"config field policy.fusion_config.rgb_init: {path} does not exist; make it with "
            f"`python -m rgbs_jax.pretrain --image-size {size} --width {width} --out {path}`"
        )
    pcfg = PretrainConfig(image_size=size, width=width, crop_ratio=cfg.data.crop_ratio)
    print(
        f"pretrained trunk {path} is missing: making it first (python -m rgbs_jax.pretrain "
        f"--image-size {size} --width {width})",
        flush=True,
    )
    trunk, result = pretrain(pcfg)
    save_trunk(path, trunk, pcfg, result)
    print(
        f"wrote {path}: held-out keypoint error {result['heldout_px']:.2f} px (mean predictor "
        f"{result['heldout_mean_predictor_px']:.2f} px)",
        flush=True,
    )
    return path


# ----------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m rgbs_jax.pretrain",
        description="Pretrain the RGB ResNet-18 trunk on simulator frames (keypoints of the object, "
        "fingertips and palm in both cameras) and write a checkpoint that "
        "policy.fusion_config.rgb_init='pretrained:DIR' loads; stands in for ImageNet.",
    )
    ap.add_argument(
        "--preset",
        choices=sorted(PRESET_TRUNKS),
        default=None,
        help="image size and trunk width of a preset's fusion (cpu: 64 px, width 16)",
    )
    ap.add_argument(
        "--out",
        default=None,
        help="checkpoint directory (default: <runs-dir>/pretrained/trunk_w<width>_group_<size>px)",
    )
    ap.add_argument("--runs-dir", default="runs")
    for f in dataclasses.fields(PretrainConfig):
        if f.name == "tasks":
            ap.add_argument("--tasks", nargs="+", default=None)
        else:
            ap.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=None)
    ap.add_argument(
        "--frames",
        default=None,
        help="cache of the rendered frames (.npz): read when "
        "it was rendered with the same image size, tasks, scenes and seed, else written",
    )
    ap.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="stop training after this many "
        "minutes (compilation included) even if --steps are not done; the checkpoint's "
        "result says how many steps ran (steps_trained)",
    )
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    kw: dict[str, Any] = dict(PRESET_TRUNKS.get(args.preset, {}))
    for f in dataclasses.fields(PretrainConfig):
        v = getattr(args, f.name)
        if v is not None:
            kw[f.name] = v
    try:
        cfg = PretrainConfig(**kw)
    except ValueError as e:
        ap.error(str(e))
    out = args.out or default_trunk_dir(args.runs_dir, cfg.image_size, cfg.width, cfg.norm)
    data = load_or_make_dataset(cfg, args.frames, progress=not args.no_progress)
    if args.max_minutes is not None and not args.max_minutes > 0:
        ap.error(f"--max-minutes must be > 0, got {args.max_minutes}")
    trunk, result = pretrain(
        cfg,
        data,
        progress=not args.no_progress,
        max_seconds=None if args.max_minutes is None else 60 * args.max_minutes,
    )
    path = save_trunk(out, trunk, cfg, result)
    print(json.dumps({k: v for k, v in result.items() if k != "curve"}, indent=1))
    print(
        f"wrote {path}: held-out keypoint error {result['heldout_px']:.2f} px "
        f"(mean predictor {result['heldout_mean_predictor_px']:.2f} px) at {cfg.image_size} px after "
        f"{result['steps_trained']} of {cfg.steps} steps; "
        f"use it with --set policy.fusion_config.rgb_init=pretrained:{path}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
