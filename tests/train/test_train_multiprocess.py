"""Subprocess tests: data-parallel training and world-sharded evaluation on 4 host CPU devices
equal 1 device; a run killed with SIGKILL resumes bit-for-bit with at most one save interval lost and no corrupt checkpoint."""

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest
from rgbs_train_testutil import write_dataset

from rgbs_jax import checkpoint as ckpt

HERE = os.path.dirname(os.path.abspath(__file__))
CHILD = os.path.join(HERE, "rgbs_train_child.py")


def _env(tmp_path, devices=None):
    env = dict(os.environ)
    env["PYTHONPATH"] = HERE + os.pathsep + env.get("PYTHONPATH", "")
    env["JAX_PLATFORMS"] = "cpu"
    # the resumed child reuses the killed child's compilation
    env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / "jax_cache")
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    if devices:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    return env


def _child_on_4_devices(tmp_path, mode):
    """Runs the child's `mode` on 4 host devices; returns the JSON of its last line."""
    ds = write_dataset(tmp_path / "demos.zarr")
    p = subprocess.run(
        [sys.executable, CHILD, mode, str(tmp_path), str(ds)],
        env=_env(tmp_path, 4),
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_sharded_step_on_4_devices_equals_1(tmp_path):
    r = _child_on_4_devices(tmp_path, "shard")
    # Same math, different reduction order over the sharded batch: the losses agree to float32
    # round-off, and so do the weights, except where Adam turns round-off into a step: a weight
    # whose gradient is near zero moves by about +-lr per step on the sign of that noise (its
    # first update is lr * g / |g|), so a few weights may differ by up to 2 lr per step, no more.
    assert abs(r["loss1"] - r["loss4"]) <= 1e-4 * abs(r["loss1"]), r
    assert r["frac_over_1e-5"] <= 1e-3, r
    assert r["max_abs_diff"] <= 2 * r["lr"] * r["steps"], r


@pytest.mark.slow  # ~200 s on the 2-core CPU (a 4-device child process compiles the rollout twice)
def test_sharded_evaluation_on_4_devices_equals_1(tmp_path):
    """What sharding the worlds guarantees (MuJoCo C physics, the CPU default): the same actions give
    bit-equal physics, touch and saliency on 1 and 4 devices (a world's MuJoCo C step does not
    depend on the scratch MjData it lands in, tests/sim/test_cphysics.py; touch sums its short
    axes with `precise.dot_last`, as XLA:CPU's reduce rounds with the batch size: 6e-8 in the
    tactile readings before). The policy, given bit-equal first observations, plans actions that
    differ by round-off (2.3e-7; its float32 convolutions and matmuls run on a batch of 4 or 1), so
    the closed loop diverges by round-off only: final qpos 1.3e-6 apart, and 3 of the 27648 recorded
    saliency pixels 1/255 apart (a value at a rounding boundary of uint8). A sharding bug (worlds
    mixed up between shards, wrong records picked) moves whole worlds and blobs, far past these."""
    r = _child_on_4_devices(tmp_path, "eval_shard")
    assert r["moved"] > 0.05, r  # the policy drove the arm
    assert r["error"] == [0, 0, 0, 0], r
    assert r["success_equal"], r
    # frames of the 2 recorded worlds; final qpos; env.rollout's records (time, worlds, nq)
    assert r["shapes"] == [[3, 2, 2, 48, 48], [4, 29], [3, 4, 29]], r
    d = r["diffs"]
    for k in (
        "first_proprio",
        "first_rgb",
        "first_saliency",
        "first_tactile",
        "env_0",
        "env_1",
        "env_2",
        "open_qpos",
        "open_saliency",
        "open_tactile",
    ):
        assert d[k] == 0.0, (k, r)
    assert r["open_saliency_max"] > 0.5, r  # in that open loop the hand touched something
    # closed loop: the policy's round-off, then its divergence
    assert d["first_chunk"] <= 1e-5, r
    assert d["final_qpos"] < 1e-3, r
    assert r["saliency_frames_max"] > 128, r  # the recorded frames show touch
    assert d["saliency_frames"] <= 1.0 and r["saliency_frames_differing"] <= 1e-3, r
    assert "non-GPU devices" in r["render_refused"] and "render=False" in r["render_refused"], r


def _csv_steps(run_dir):
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [int(r["step"]) for r in csv.DictReader(f)]


@pytest.mark.slow
def test_sigkill_during_training_resumes_bit_for_bit(tmp_path):
    ds = write_dataset(tmp_path / "demos.zarr")
    steps, every = 60, 2
    run_dir = tmp_path / "killed"
    args = [sys.executable, CHILD, "train", str(tmp_path), str(ds)]
    child = subprocess.Popen(
        args + ["killed", str(steps), str(every)],
        env=_env(tmp_path),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 900
    while ckpt.latest_step(run_dir) is None:
        assert child.poll() is None, child.stderr.read()[-3000:]
        assert time.time() < deadline, "no checkpoint appeared"
        time.sleep(0.05)
    time.sleep(random.uniform(0.0, 1.0))  # somewhere in the middle of steps and saves
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert child.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    last = ckpt.latest_step(run_dir)
    reached = max(_csv_steps(run_dir))
    assert last < steps and reached - last <= every, (last, reached)
    for s in sorted(int(p) for p in os.listdir(run_dir / "checkpoints") if p.isdigit()):
        assert ckpt.load_policy(run_dir, step=s).step == s  # every committed checkpoint is whole
    p = subprocess.run(
        args + ["killed", str(steps), str(every)], env=_env(tmp_path), capture_output=True, text=True, timeout=1200
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert f"resumed {run_dir} from step {last}" in p.stdout
    ref = subprocess.run(
        args + ["whole", str(steps), str(every)], env=_env(tmp_path), capture_output=True, text=True, timeout=1200
    )
    assert ref.returncode == 0, ref.stderr[-3000:]
    a, b = ckpt.load_policy(run_dir), ckpt.load_policy(tmp_path / "whole")
    assert a.step == b.step == steps
    for x, y in zip(jax.tree_util.tree_leaves(a.variables), jax.tree_util.tree_leaves(b.variables)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert _csv_steps(run_dir) == list(range(1, steps + 1))
