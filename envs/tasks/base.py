"""What a task is: its scene, initial-state ranges, evaluation states, success test and occlusion.

A task is static data plus two pure JAX functions (`place`, `success`) on one world's state, so
that the env can vmap them over worlds.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

# Occlusion rectangle, the same for all tasks: a fraction of the image side, centred on the
# projection of the task's `focus_point` in each camera (paper Table 1, "occluded").
OCCLUSION_FRACTION = 0.36


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """A simulated task (paper App. A.1).

    Attributes:
      name: registry key.
      xml: MJCF scene (robot + cameras + task objects).
      episode_steps: control steps (20 Hz) of an episode.
      num_demos: demonstrations the paper collects for it.
      demo_low, demo_high: (2,) bounds (m) of the uniform demo-time initial (x, y) of the object.
      eval_states: (N, 2) fixed evaluation initial (x, y) of the object.
      focus_point: (3,) world point (m) at the centre of the task-relevant region; the occlusion
        rectangle of each camera is centred on its projection.
      object_body: body name of the manipulated object (its geoms define the tactile SDF).
      contacts_per_world: MuJoCo contact budget of one world (sizes `naconmax`).
      place: (qpos, mocap_pos, init (2,)) -> (qpos, mocap_pos): puts the object at `init`.
      success: (qpos, xpos) -> bool: the task's success test on one world's state.
      description: one line for the CLI and README.
    """

    name: str
    xml: pathlib.Path
    episode_steps: int
    num_demos: int
    demo_low: tuple[float, float]
    demo_high: tuple[float, float]
    eval_states: np.ndarray
    focus_point: tuple[float, float, float]
    object_body: str
    contacts_per_world: int
    place: Callable
    success: Callable
    description: str


def grid(low, high, nx: int, ny: int) -> np.ndarray:
    """(nx * ny, 2) grid of (x, y) points covering the rectangle [low, high], edges included."""
    xs = np.linspace(low[0], high[0], nx)
    ys = np.linspace(low[1], high[1], ny)
    return np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)


def seeded_uniform(low, high, n: int, seed: int) -> np.ndarray:
    """(n, 2) points uniform in [low, high] from a fixed seed (a reproducible evaluation set)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(low, high, size=(n, 2)).astype(np.float32)


def centred(centre, size) -> tuple[tuple[float, float], tuple[float, float]]:
    """(low, high) of a rectangle of `size` (m, (sx, sy)) centred at `centre` (x, y)."""
    lo = (centre[0] - size[0] / 2, centre[1] - size[1] / 2)
    hi = (centre[0] + size[0] / 2, centre[1] + size[1] / 2)
    return lo, hi


EVAL_STATE_SETS = ("all", "demo_range", "outer_ring")
SPREAD_SEED = 0  # the fixed permutation `take_eval_states` draws a spread subset from


def in_demo_range(task: TaskSpec, tol: float = 1e-6) -> np.ndarray:
    """(N,) bool: which of `task.eval_states` lie inside the demonstration rectangle
    [demo_low, demo_high] (edges included, within `tol` m)."""
    s = np.asarray(task.eval_states, np.float64)
    lo, hi = np.asarray(task.demo_low, np.float64), np.asarray(task.demo_high, np.float64)
    return np.all((s >= lo - tol) & (s <= hi + tol), axis=1)


def select_eval_states(task: TaskSpec, which: str = "all") -> np.ndarray:
    """Indices (ascending, int) into `task.eval_states` of one set of evaluation states:
    "all"; "demo_range": those inside the demonstration rectangle (`in_demo_range`);
    "outer_ring": the others. For pick_place: 121 / 49 (the inner 7 x 7) / 72."""
    if which not in EVAL_STATE_SETS:
        raise ValueError(f"evaluation states must be one of {list(EVAL_STATE_SETS)}, got {which!r}")
    n = len(task.eval_states)
    if which == "all":
        return np.arange(n)
    inside = in_demo_range(task)
    return np.flatnonzero(inside if which == "demo_range" else ~inside)


def take_eval_states(selected, n: int, spread: bool, seed: int = SPREAD_SEED) -> np.ndarray:
    """`n` of the `selected` indices: the first n (spread=False), or n spread over the selection
    (spread=True: the first n of a fixed seeded permutation of it, sorted)."""
    selected = np.asarray(selected)
    if not 1 <= n <= len(selected):
        raise ValueError(f"n must be in [1, {len(selected)}] (the selected states), got {n}")
    if not spread:
        return selected[:n]
    perm = np.random.default_rng(seed).permutation(len(selected))
    return np.sort(selected[perm[:n]])


def set_free_joint_xy(qpos, qpos_adr: int, init, z: float):
    """qpos with the free joint at `qpos_adr` placed at (init[0], init[1], z), identity rotation."""
    pose = jnp.concatenate([init[:2], jnp.array([z]), jnp.array([1.0, 0.0, 0.0, 0.0])])
    return qpos.at[qpos_adr : qpos_adr + 7].set(pose.astype(qpos.dtype))
