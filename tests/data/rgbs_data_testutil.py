"""Tiny deterministic episodes for the data tests (H = W = 8, P = 16, 2 cameras)."""

import numpy as np

from rgbs_jax.data.storage import STEP_KEYS, DatasetSchema, DatasetWriter

TASK = "cube_lift"
INIT_DIM = 5
CHUNK_BYTES = 2048  # small chunks: episodes straddle chunk boundaries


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
        elif dtype == np.dtype(bool):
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


def assert_episode_equals(ds, i, seed):
    """Episode i of a loaded dataset is exactly make_episode(seed, episode_length(seed))."""
    steps, meta = ds.episode(i)
    ref_steps, ref_meta = make_episode(seed, episode_length(seed))
    for key in STEP_KEYS:
        assert steps[key].dtype == ref_steps[key].dtype, key
        np.testing.assert_array_equal(steps[key], ref_steps[key], err_msg=key)
    assert meta["seed"] == seed and meta["task"] == TASK and meta["length"] == episode_length(seed)
    for key in ("K", "R", "t", "init_state"):
        np.testing.assert_array_equal(meta[key], ref_meta[key], err_msg=key)


def write_seeds(path, seeds, **kw):
    """Appends make_episode(s, episode_length(s)) for each seed; returns the episode ends."""
    with DatasetWriter(path, tiny_schema(), {"collector": "test"}, chunk_bytes=CHUNK_BYTES, **kw) as w:
        for s in seeds:
            w.append_episode(*make_episode(s, episode_length(s)))
        return w.episode_ends
