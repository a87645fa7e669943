"""Crash safety of the dataset store: SIGKILL at chosen file writes and at random moments."""

import json
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from rgbs_data_testutil import (
    CHUNK_BYTES,
    assert_episode_equals,
    tiny_schema,
    write_seeds,
)

from rgbs_jax.data import storage
from rgbs_jax.data.storage import STEP_KEYS, DatasetWriter, load_dataset

CHILD = Path(__file__).parent / "crash_writer_child.py"


def _run_child(path, num_seeds, *kill, timeout=120):
    return subprocess.run(
        [sys.executable, str(CHILD), str(path), str(num_seeds), str(CHUNK_BYTES), *map(str, kill)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _check_after_crash(path, num_seeds):
    """Committed episodes are a prefix of seeds 0.., intact; a writer reopens, cleans and resumes."""
    ds = load_dataset(path)
    seeds = [int(s) for s in ds.episodes["seed"]]
    assert seeds == list(range(len(seeds))), seeds  # in order, no duplicates
    for i, s in enumerate(seeds):
        assert_episode_equals(ds, i, s)
    plain_ends = zarr.open(str(path), mode="r")["meta/episode_ends"][:]
    # a plain reader sees a consistent prefix (at most one episode behind the commit record)
    assert len(plain_ends) in (len(seeds), len(seeds) - 1)
    np.testing.assert_array_equal(plain_ends, ds.episode_ends[: len(plain_ends)])
    with DatasetWriter(path, tiny_schema(), chunk_bytes=CHUNK_BYTES) as w:  # recovery
        assert w.num_episodes == len(seeds)
    root = zarr.open(str(path), mode="r")
    np.testing.assert_array_equal(root["meta/episode_ends"][:], ds.episode_ends)
    for key in STEP_KEYS:
        assert root[f"data/{key}"].shape[0] == ds.num_frames, key
    assert not list(path.rglob(f"*{storage._TMP_SUFFIX}"))
    return len(seeds)


def _kill_points(tmp_path):
    """A template store with episode 0 committed, and the writes the next append takes."""
    template = tmp_path / "template.zarr"
    write_seeds(template, [0])
    probe = tmp_path / "probe.zarr"
    shutil.copytree(template, probe)
    out = _run_child(probe, 2)
    assert out.returncode == 0, out.stderr
    (n_writes,) = [int(line.split()[1]) for line in out.stdout.splitlines() if line.startswith("writes")]
    return template, n_writes


def _kill_at_writes(tmp_path, points, modes):
    template, n_writes = _kill_points(tmp_path)
    assert n_writes > 20  # data arrays, chunks, meta rows, commit, episode_ends
    outcomes = set()
    for k in points(n_writes):
        for mode in modes(k):
            path = tmp_path / f"kill_{k}_{mode}.zarr"
            shutil.copytree(template, path)
            out = _run_child(path, 2, k, mode)
            assert out.returncode == -signal.SIGKILL, (k, mode, out.stdout, out.stderr)
            committed = _check_after_crash(path, 2)
            outcomes.add(committed)
            write_seeds(path, range(committed, 3))  # resume in-process
            assert _check_after_crash(path, 3) == 3
            shutil.rmtree(path)
    assert outcomes == {1, 2}  # killed both before and after the commit point


def test_sigkill_at_file_writes_then_resume(tmp_path):
    # every fourth write of the data phase, and every write of the commit phase (the last ones:
    # meta rows, commit record, episode_ends chunk and shape)
    modes = ("before", "torn", "after")
    points = lambda n: sorted(set(range(1, n + 1, 4)) | set(range(n - 8, n + 1)))  # noqa: E731
    _kill_at_writes(tmp_path, points, lambda k: [modes[k % 3]])


@pytest.mark.slow
def test_sigkill_at_every_file_write_all_modes(tmp_path):
    _kill_at_writes(tmp_path, lambda n: range(1, n + 1), lambda k: ["before", "torn", "after"])


def test_sigkill_while_creating_the_store(tmp_path):
    out = _run_child(tmp_path / "probe.zarr", 0)
    (n_writes,) = [int(line.split()[1]) for line in out.stdout.splitlines() if line.startswith("open_writes")]
    assert n_writes > 10  # root, arrays, commit record
    for k in sorted(set(range(1, n_writes + 1, 4)) | {n_writes}):
        path = tmp_path / f"create_{k}.zarr"
        out = _run_child(path, 2, k, ("before", "torn", "after")[k % 3])
        assert out.returncode == -signal.SIGKILL, (k, out.stdout, out.stderr)
        assert not path.exists()  # built aside, renamed into place by the last step
        write_seeds(path, [0, 1])
        assert _check_after_crash(path, 2) == 2
        assert sorted(p.name for p in tmp_path.glob(f"create_{k}.zarr*")) == [path.name, path.name + ".lock"]


def test_sigkill_at_random_moments_then_resume(tmp_path):
    path = tmp_path / "ds.zarr"
    num_seeds, rng = 40, random.Random(1234)
    killed_mid_append = 0
    for _ in range(5):
        proc = subprocess.Popen(
            [sys.executable, str(CHILD), str(path), str(num_seeds), str(CHUNK_BYTES)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        while proc.stdout.readline().strip() != "ready":
            pass
        time.sleep(rng.uniform(0.02, 0.5))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        if proc.returncode != -signal.SIGKILL:
            break  # finished before the kill
        rows = zarr.open(str(path), mode="r")["data/rgb"].shape[0]
        committed = _check_after_crash(path, num_seeds)
        killed_mid_append += rows != load_dataset(path).num_frames or committed == 0
    out = _run_child(path, num_seeds)
    assert out.returncode == 0, out.stderr
    assert _check_after_crash(path, num_seeds) == num_seeds
    assert json.loads((path / "meta/commit/zarr.json").read_text())["attributes"]["seeds"] == list(range(num_seeds))
    print(f"random kills that hit a partially written episode: {killed_mid_append}")
