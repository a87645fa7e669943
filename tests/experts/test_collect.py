"""Collection: a tiny collection round-trips through the dataset (stored content equals what the
rollout produced), resumes without duplicates, refuses bad input; a SIGKILLed CLI resumes (slow)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rgbs_jax import collect as collect_lib
from rgbs_jax.data.storage import load_dataset
from rgbs_jax.experts.rollout import runner_for

TASK = "rotate_cross"
STEPS = 10  # tiny episodes: the expert has not finished, so each is stored full length


def test_episode_length_trims_after_finish():
    f = np.zeros(30, bool)
    assert collect_lib.episode_length(f) == 30
    f[12:] = True
    assert collect_lib.episode_length(f, hold=5) == 18
    assert collect_lib.episode_length(f, hold=50) == 30


def test_collection_round_trip_and_resume(env_factory, tmp_path):
    env = env_factory(TASK)
    out = tmp_path / "demo.zarr"
    batches = []
    res = collect_lib.collect(
        env,
        out,
        2,
        seed=5,
        num_steps=STEPS,
        require_success=False,
        progress=False,
        on_batch=lambda rec, seeds: batches.append((rec, seeds)),
    )
    assert res == {"kept": 2, "tried": 2, "new": 2}
    ((rec, seeds),) = batches
    assert seeds == [5, 6]
    ds = load_dataset(out)
    assert ds.num_episodes == 2
    for i in range(2):
        steps, meta = ds.episode(i)
        assert int(meta["seed"]) == seeds[i] and meta["task"] == TASK
        for key in (
            "rgb",
            "proprio",
            "action",
            "tactile",
            "contact_pos",
            "contact_force",
            "contact_mag",
            "contact_mask",
        ):
            np.testing.assert_array_equal(steps[key], rec[key][:, i].astype(steps[key].dtype), err_msg=key)
        assert steps["rgb"].dtype == np.uint8 and steps["rgb"].shape == (STEPS, 2, 48, 48, 3)
        assert steps["rgb"].max() > 0  # rendered, not black
        np.testing.assert_allclose(meta["K"], np.asarray(env.cameras.K), rtol=1e-6)
        np.testing.assert_allclose(meta["R"], np.asarray(env.cameras.R), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(meta["t"], np.asarray(env.cameras.t), rtol=1e-6, atol=1e-7)
        # init_state = [object (x, y), qpos]: the cross's base sits at the episode's init
        init_state = np.asarray(meta["init_state"])
        assert init_state.shape == (2 + env.mj_model.nq,)
        assert env.task.demo_low[0] <= init_state[0] <= env.task.demo_high[0]
        # the first stored proprio is the reset state's joints, the first action the expert's
        np.testing.assert_allclose(steps["proprio"][0], init_state[2:24], atol=1e-6)
    # the episodes of one seed are the same whatever batch they ran in: re-run seed 6 first
    # (the runner collect used: its default expert, "touch", with its default noise share)
    _, _, _, again = runner_for(env, "touch", noise_share=0.5).run(
        np.asarray([6, 7]), STEPS, record=collect_lib._collect_record
    )
    np.testing.assert_allclose(np.asarray(again["action"])[:, 0], rec["action"][:, 1], atol=1e-5)

    # resume: asking for 3 adds one new seed, the committed episodes stay as they were
    before = [ds.episode(i)[0]["action"].copy() for i in range(2)]
    res = collect_lib.collect(env, out, 3, seed=5, num_steps=STEPS, require_success=False, progress=False)
    assert res["new"] == 1 and res["kept"] == 3
    ds = load_dataset(out)
    seeds_stored = [int(ds.episode(i)[1]["seed"]) for i in range(3)]
    assert seeds_stored == [5, 6, 7]
    for i in range(2):
        np.testing.assert_array_equal(ds.episode(i)[0]["action"], before[i])
    # already complete: nothing to do
    assert collect_lib.collect(env, out, 3, seed=5, num_steps=STEPS, require_success=False, progress=False)["new"] == 0


def test_successful_only_gives_up_with_a_clear_error(env_factory, tmp_path):
    # 10 steps never reach success: the successful-only collection keeps nothing and stops.
    env = env_factory(TASK)
    with pytest.raises(RuntimeError, match="gave up after 4 tried seeds: 0 of 1"):
        collect_lib.collect(env, tmp_path / "none.zarr", 1, num_steps=STEPS, max_tries=4, progress=False)


def test_bad_input_is_refused(env_factory, tmp_path, capsys):
    with pytest.raises(SystemExit):
        collect_lib.main(["--task", "stack_cups"])
    assert "stack_cups" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        collect_lib.main(["--task", TASK, "--episodes", "0"])
    assert "--episodes must be >= 1, got 0" in capsys.readouterr().err
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        collect_lib.check_out_dir(f)
    # a path under a regular file can never be created (even by root)
    with pytest.raises(SystemExit):
        collect_lib.main(["--task", TASK, "--out", str(f / "d.zarr")])
    assert f"--out {str(f / 'd.zarr')!r} is not writable" in capsys.readouterr().err
    locked = tmp_path / "ro"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if not os.access(locked, os.W_OK):  # (root may write anywhere)
            with pytest.raises(ValueError, match="not writable"):
                collect_lib.check_out_dir(locked / "sub" / "d.zarr")
    finally:
        locked.chmod(0o700)
    env = env_factory(TASK)
    with pytest.raises(ValueError, match="episodes must be a positive int, got 0"):
        collect_lib.collect(env, tmp_path / "x.zarr", 0)


def _commit_seeds(path: Path):
    rec = path / "meta" / "commit" / "zarr.json"
    if not rec.exists():
        return []
    try:
        return json.loads(rec.read_text())["attributes"]["seeds"]
    except (ValueError, KeyError):
        return []


@pytest.mark.slow
def test_killed_cli_collection_resumes_without_duplicates(tmp_path):
    out = tmp_path / "kill.zarr"
    cmd = [
        sys.executable,
        "-m",
        "rgbs_jax.collect",
        "--task",
        TASK,
        "--episodes",
        "6",
        "--worlds",
        "2",
        "--image-size",
        "16",
        "--steps",
        "6",
        "--keep-all",
        "--seed",
        "3",
        "--out",
        str(out),
    ]
    env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 900
        while len(_commit_seeds(out)) < 1 and time.time() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, "collection ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    killed_with = _commit_seeds(out)
    assert 1 <= len(killed_with) < 6
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ds = load_dataset(out)
    seeds = [int(ds.episode(i)[1]["seed"]) for i in range(ds.num_episodes)]
    assert sorted(seeds) == list(range(3, 9)) and len(set(seeds)) == 6
    assert seeds[: len(killed_with)] == killed_with
    assert ds.episode_ends[-1] == 6 * 6
