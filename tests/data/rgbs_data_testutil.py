"""Tiny deterministic episodes for the data tests (H = W = 8, P = 16, 2 cameras)."""

import numpy as np

from rgbs_jax.data.storage import DatasetSchema

TASK = "cube_lift"
INIT_DIM = 5


def tiny_schema(task: str = TASK) -> DatasetSchema:
    return DatasetSchema(
        task=task,
        camera_names=("front", "wrist"),
        image_size=(8, 8),
        num_contacts=16,
        tactile_node_names=tuple(f"node{i:02d}" for i in range(44)),
        init_state_dim=INIT_DIM,
    )


def rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def make_episode(seed: int, length: int, schema: DatasetSchema | None = None):
    """(steps, episode_meta) that depend only on (seed, length)."""
    schema = schema or tiny_schema()
    rng = np.random.default_rng(seed)
    steps = {}
    for key, (shape, dtype) in schema.step_spec().items():
        if dtype == np.uint8:
            steps[key] = rng.integers(0, 256, (length, *shape), dtype=np.uint8)
        elif dtype == bool:
            steps[key] = rng.random((length, *shape)) < 0.3
        else:
            steps[key] = rng.normal(size=(length, *shape)).astype(np.float32)
    steps["contact_mag"] = np.abs(steps["contact_mag"])
    c = schema.num_cameras
    k = np.array([[60.0, 0.0, 3.5], [0.0, 60.0, 3.5], [0.0, 0.0, 1.0]])
    meta = {
        "K": np.stack([k] * c),
        "R": np.stack([rotation(rng) for _ in range(c)]),
        "t": rng.normal(size=(c, 3)),
        "seed": int(seed),
        "init_state": rng.normal(size=(schema.init_state_dim,)),
        "task": schema.task,
    }
    return steps, meta


def episode_length(seed: int) -> int:
    """Episode length used by the crash tests (varied, some shorter than a chunk)."""
    return 3 + (seed * 7) % 23
