"""The fault suite's scratch directory: the tiny collection and training runs its groups share.

Everything runs on the CPU at 36 px with 2 worlds and 8-step episodes (scripted expert, failed
episodes kept), so one collection start costs seconds once XLA's compilation cache (in the
workspace) and MuJoCo Warp's kernel cache are warm. Reference artifacts (an uninterrupted
collection, an uninterrupted training run, an exported policy) are built once and reused.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

IMAGE_SIZE = 36  # the fusion needs >= 33 px after the 0.95 crop
WORLDS = 2
EPISODE_STEPS = 8


class Workspace:
    """Paths, commands and the shared reference artifacts under `root`.

    Args:
      root: scratch directory (created).
      episodes: episodes of the collections.
      train_steps, save_every: the killed training run's length and checkpoint interval.
    """

    def __init__(self, root, episodes: int = 60, train_steps: int = 600, save_every: int = 10):
        self.root = Path(root).absolute()
        self.root.mkdir(parents=True, exist_ok=True)
        self.episodes, self.train_steps, self.save_every = episodes, train_steps, save_every
        self.runs = self.root / "runs"
        self._timing: dict | None = None

    # -- processes ------------------------------------------------------------------------------
    def env(self) -> dict:
        e = dict(os.environ)
        e.update(JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1", JAX_COMPILATION_CACHE_DIR=str(self.root / "xla_cache"))
        return e

    def collect_cmd(self, out, episodes: int | None = None) -> list[str]:
        return [
            sys.executable,
            "-m",
            "rgbs_jax.collect",
            "--task",
            "pick_place",
            "--episodes",
            str(episodes or self.episodes),
            "--worlds",
            str(WORLDS),
            "--image-size",
            str(IMAGE_SIZE),
            "--steps",
            str(EPISODE_STEPS),
            "--keep-all",
            "--out",
            str(out),
        ]

    def train_sets(self, dataset, steps: int | None = None) -> list[str]:
        sets = [
            f"data.dataset={dataset}",
            f"data.image_size={IMAGE_SIZE}",
            "data.val_episodes=0",
            f"train.steps={steps or self.train_steps}",
            "train.batch_size=4",
            "train.log_every=1",
            f"train.save_every={self.save_every}",
            "train.keep=2",
            "train.open_loop_every=0",
            "train.eval_every=0",
            "optim.warmup_steps=0",
            "policy.action_horizon=8",
            "policy.n_action_steps=4",
            "policy.head_config.down_dims=[32, 64, 128]",
        ]
        return sets

    def train_cmd(self, name: str, dataset, steps: int | None = None, export: bool = False) -> list[str]:
        cmd = [
            sys.executable,
            "-m",
            "rgbs_jax.train",
            "--preset",
            "cpu",
            "--runs-dir",
            str(self.runs),
            "--name",
            name,
            "--no-eval",
            "--no-progress",
        ]
        if not export:
            cmd.append("--no-export")
        for s in self.train_sets(dataset, steps):
            cmd += ["--set", s]
        return cmd

    def run(self, cmd, timeout: float = 1800) -> subprocess.CompletedProcess:
        p = subprocess.run(cmd, env=self.env(), capture_output=True, text=True, timeout=timeout)
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd[1:4])} failed ({p.returncode}):\n{p.stderr[-3000:]}")
        return p

    # -- reference artifacts ---------------------------------------------------------------------
    @property
    def reference_dataset(self) -> Path:
        return self.root / "reference.zarr"

    def ensure_reference_dataset(self) -> dict:
        """Collects the uninterrupted reference (timed: first commit and end, seconds from start)."""
        path, timing_file = self.reference_dataset, self.root / "reference_timing.json"
        if self._timing is None and timing_file.exists() and committed_episodes(path) == self.episodes:
            self._timing = json.loads(timing_file.read_text())
        if self._timing is not None:
            return self._timing
        shutil.rmtree(path, ignore_errors=True)
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            self.collect_cmd(path), env=self.env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        first = None
        while proc.poll() is None:
            if first is None and committed_episodes(path) > 0:
                first = time.perf_counter() - t0
            time.sleep(0.02)
        if proc.returncode != 0:
            raise RuntimeError(f"reference collection failed:\n{proc.stderr.read()[-3000:]}")
        total = time.perf_counter() - t0
        batches = -(-self.episodes // WORLDS)
        first = total if first is None else first
        self._timing = {"first_commit_s": first, "total_s": total, "batch_s": (total - first) / max(1, batches - 1)}
        timing_file.write_text(json.dumps(self._timing))
        return self._timing

    def ensure_run(self, name: str, steps: int | None = None, export: bool = False) -> Path:
        """A finished training run on the reference dataset (trained once, reused)."""
        self.ensure_reference_dataset()
        run_dir = self.runs / name
        steps = steps or self.train_steps
        done = (run_dir / "checkpoints" / str(steps) / "checksums.json").exists()
        if not done or (export and not (run_dir / "policy.rgbs").exists()):
            self.run(self.train_cmd(name, self.reference_dataset, steps, export=export))
        return run_dir


def committed_episodes(path) -> int:
    """Episodes in a dataset's commit record (0 if there is no store yet, -1 if unreadable)."""
    rec = Path(path) / "meta" / "commit" / "zarr.json"
    if not rec.exists():
        return 0
    try:
        return len(json.loads(rec.read_text())["attributes"]["episode_ends"])
    except (ValueError, KeyError, OSError):
        return -1
