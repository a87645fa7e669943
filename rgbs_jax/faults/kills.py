"""SIGKILL trials of collection and training (see the package docstring)."""

from __future__ import annotations

import csv
import random
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np

from rgbs_jax.faults import GroupResult, Outcome
from rgbs_jax.faults.workspace import Workspace, committed_episodes


def _kill_after(proc: subprocess.Popen, delay: float, watch=None) -> tuple[bool, object]:
    """Waits `delay` s (calling watch() meanwhile), then SIGKILLs; (killed, last watch value)."""
    t0, seen = time.perf_counter(), None
    while time.perf_counter() - t0 < delay and proc.poll() is None:
        if watch is not None:
            seen = watch(seen)
        time.sleep(0.01)
    if watch is not None:
        seen = watch(seen)
    if proc.poll() is not None:
        return False, seen
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return True, seen


# -- collection ---------------------------------------------------------------------------------


def _same_episode(ds, i: int, ref, j: int) -> bool:
    a, am = ds.episode(i)
    b, bm = ref.episode(j)
    if any(np.asarray(a[k]).tobytes() != np.asarray(b[k]).tobytes() for k in b):
        return False
    return all(np.asarray(am[k]).tobytes() == np.asarray(bm[k]).tobytes() for k in bm)


def check_store(path: Path, ref, seen: int) -> tuple[Outcome, bool]:
    """The store after a kill against the reference: (outcome, an unfinished episode was present)."""
    import zarr

    from rgbs_jax.data.storage import load_dataset

    if not (path / "zarr.json").exists():
        return Outcome("", True, "killed before the store existed"), False
    try:
        ds = load_dataset(path)
    except Exception as e:  # noqa: BLE001  any failure to open is what this trial looks for
        return Outcome("", False, f"the store does not open: {type(e).__name__}: {e}"), False
    n = ds.num_episodes
    seeds = [int(s) for s in ds.episodes["seed"]]
    dup = len(seeds) - len(set(seeds))
    corrupt = sum(not _same_episode(ds, i, ref, s) for i, s in enumerate(seeds) if s < ref.num_episodes)
    lost = max(0, seen - n)
    rows = zarr.open_group(str(path), mode="r")["data/rgb"].shape[0]
    partial = rows > ds.num_frames
    ok = dup == 0 and corrupt == 0 and lost == 0 and seeds == list(range(n))
    detail = f"{n} episodes ({seen} seen committed before the kill)"
    if not ok:
        detail += f"; duplicated {dup}, corrupted {corrupt}, lost {lost}, seeds {seeds[:8]}..."
    return Outcome("", ok, detail, lost=lost), partial


def _check_finished(path: Path, ref, case: str, err: str) -> Outcome:
    from rgbs_jax.data.storage import load_dataset

    if err:
        return Outcome(case, False, f"the collector failed: {err}")
    ds = load_dataset(path)
    bad = [i for i in range(ds.num_episodes) if not _same_episode(ds, i, ref, i)]
    ok = ds.num_episodes == ref.num_episodes and not bad
    return Outcome(
        case,
        ok,
        f"{ds.num_episodes} of {ref.num_episodes} episodes, {len(bad)} differ from the uninterrupted collection",
    )


def collection_kills(ws: Workspace, trials: int, rng: random.Random) -> GroupResult:
    from rgbs_jax.data.storage import load_dataset

    t_start = time.perf_counter()
    timing = ws.ensure_reference_dataset()
    ref = load_dataset(ws.reference_dataset)
    path = ws.root / "killed.zarr"
    shutil.rmtree(path, ignore_errors=True)
    # delays from half the start-up time (imports, compilation: nothing is written before) to a few
    # batches past the first commit, so that most kills land while episodes are being written
    lo, hi = 0.5 * timing["first_commit_s"], timing["first_commit_s"] + 4 * timing["batch_s"]
    outcomes, partial_kills, before_store = [], 0, 0

    def watch(seen):
        return max(seen or 0, committed_episodes(path))

    i = attempts = 0
    while i < trials and attempts < 3 * trials:
        attempts += 1
        delay = rng.uniform(lo, hi)
        proc = subprocess.Popen(
            ws.collect_cmd(path), env=ws.env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        killed, seen = _kill_after(proc, delay, watch)
        if not killed:  # the chain finished: check it whole, then start another on a fresh store
            err = proc.stderr.read()[-500:] if proc.returncode else ""
            outcomes.append(_check_finished(path, ref, f"collection finished before kill {i + 1}", err))
            shutil.rmtree(path, ignore_errors=True)
            continue
        i += 1
        o, partial = check_store(path, ref, seen)
        o.case = f"kill {i} at {delay:.1f} s"
        partial_kills += partial
        before_store += o.detail.startswith("killed before")
        outcomes.append(o)
    p = subprocess.run(ws.collect_cmd(path), env=ws.env(), capture_output=True, text=True, timeout=1800)
    outcomes.append(_check_finished(path, ref, "final resume", p.stderr[-800:] if p.returncode else ""))
    kills = len([o for o in outcomes if o.case.startswith("kill")])
    chains = len([o for o in outcomes if not o.case.startswith("kill")])
    lost = max([o.lost for o in outcomes] + [0])
    return GroupResult(
        "collect",
        "kill -9 during `python -m rgbs_jax.collect`",
        outcomes,
        lost=f"committed episodes lost: {lost:.0f}; an unfinished episode discarded in {partial_kills} of "
        f"{kills} kills ({before_store} before the store existed)",
        checked=f"stores open, committed episodes byte-identical to an uninterrupted collection "
        f"({ref.num_episodes} episodes, 2 worlds) after each kill, and whole after each of the "
        f"{chains} finished chains of resumes",
        seconds=time.perf_counter() - t_start,
    )


# -- training -----------------------------------------------------------------------------------


def _csv_rows(run_dir: Path) -> dict[int, str]:
    path = run_dir / "metrics.csv"
    if not path.exists():
        return {}
    with open(path, newline="") as f:
        return {int(r["step"]): r.get("train/loss", "") for r in csv.DictReader(f) if r.get("step")}


def _section(log: Path, i: int) -> str:
    """The output of trial i (0-based) in the shared log."""
    return log.read_text().split(f"=== trial {i + 1}\n")[-1] if log.exists() else ""


def _unfinished_saves(run_dir: Path) -> set[str]:
    """Checkpoint directories of saves in progress: orbax temporaries, steps without checksums."""
    d = run_dir / "checkpoints"
    if not d.is_dir():
        return set()
    return {
        p.name for p in d.iterdir() if "tmp" in p.name or (p.name.isdigit() and not (p / "checksums.json").exists())
    }


def _train_states_equal(a: Path, b: Path) -> tuple[bool, str]:
    import jax
    import orbax.checkpoint as ocp

    x = ocp.StandardCheckpointer().restore(a / "train_state")
    y = ocp.StandardCheckpointer().restore(b / "train_state")
    lx, ly = jax.tree_util.tree_leaves_with_path(x), jax.tree_util.tree_leaves_with_path(y)
    if [p for p, _ in lx] != [p for p, _ in ly]:
        return False, "the train states have different structures"
    diff = [
        jax.tree_util.keystr(p) for (p, u), (_, v) in zip(lx, ly) if np.asarray(u).tobytes() != np.asarray(v).tobytes()
    ]
    return not diff, f"{len(lx)} arrays, {len(diff)} differ {diff[:3]}"


def _check_finished_run(
    ws: Workspace, run_dir: Path, whole: Path, returncode: int, case: str, err: str = ""
) -> Outcome:
    final = run_dir / "checkpoints" / str(ws.train_steps)
    if returncode != 0 or not final.exists():
        return Outcome(case, False, f"exit {returncode}: {err}")
    same, detail = _train_states_equal(final, whole / "checkpoints" / str(ws.train_steps))
    a, b = _csv_rows(run_dir), _csv_rows(whole)
    same_losses = a == b
    return Outcome(
        case,
        same and same_losses,
        f"train state at step {ws.train_steps} vs the uninterrupted run: "
        f"{detail}; per-step losses {'equal' if same_losses else 'differ'} "
        f"({len(a)} / {len(b)} rows)",
    )


def training_kills(ws: Workspace, trials: int, rng: random.Random, window: float = 8.0) -> GroupResult:
    """Kills after a delay uniform in [0, window] s from the first step after the restore (on the 2-core CPU
    a save interval of 10 steps takes ~3.3 s, ~2.8 s of it the checkpoint save)."""
    from rgbs_jax import checkpoint as ckpt

    t_start = time.perf_counter()
    ws.ensure_reference_dataset()
    whole = ws.ensure_run("whole")
    name = "killed"
    run_dir = ws.runs / name
    shutil.rmtree(run_dir, ignore_errors=True)
    log = ws.root / "train_kills.log"
    outcomes, in_save = [], 0
    i = attempts = 0
    while i < trials and attempts < 2 * trials:
        attempts += 1
        before = ckpt.latest_step(run_dir)
        stale = _unfinished_saves(run_dir)  # left by an earlier kill (the next manager cleans them)
        with open(log, "a") as out:
            out.write(f"\n=== trial {attempts}\n")
            out.flush()
            proc = subprocess.Popen(
                ws.train_cmd(name, ws.reference_dataset), env=ws.env(), stdout=out, stderr=subprocess.STDOUT, text=True
            )
            deadline = time.perf_counter() + 900
            # training has started: the run restored (its metrics.csv cut back to the checkpoint's
            # step, then "training ..." printed) and logged a step past the checkpoint
            while proc.poll() is None and (
                f"training {name}:" not in _section(log, attempts - 1)
                or max(_csv_rows(run_dir), default=0) <= (before or 0)
            ):
                if time.perf_counter() > deadline:
                    proc.kill()
                    break
                time.sleep(0.02)
            delay = rng.uniform(0.0, window)
            killed, _ = _kill_after(proc, delay)
        if not killed:  # the chain finished: compare it whole, then start another run from scratch
            outcomes.append(
                _check_finished_run(ws, run_dir, whole, proc.returncode, f"run finished before kill {i + 1}")
            )
            shutil.rmtree(run_dir, ignore_errors=True)
            continue
        text = _section(log, attempts - 1)
        i += 1
        case = f"kill {i}, {delay:.2f} s into training"
        resumed = before is None or f"from step {before}" in text
        in_save += bool(_unfinished_saves(run_dir) - stale)
        last, reached = ckpt.latest_step(run_dir), max(_csv_rows(run_dir), default=0)
        bad = []
        for s in ckpt.committed_steps(run_dir):
            try:
                if ckpt.load_policy(run_dir, step=s).step != s:
                    bad.append(s)
            except Exception as e:  # noqa: BLE001
                bad.append(f"{s}: {type(e).__name__}: {e}")
        lost = reached - (last or 0)
        ok = resumed and not bad and lost <= ws.save_every
        dirs = sorted(p.name for p in (run_dir / "checkpoints").iterdir()) if (run_dir / "checkpoints").is_dir() else []
        outcomes.append(
            Outcome(
                case,
                ok,
                f"resumed from {before}, reached step {reached}, last checkpoint "
                f"{last}; committed {ckpt.committed_steps(run_dir)} all load, unloadable {bad}; "
                f"directories {dirs}",
                lost=lost,
            )
        )
    p = subprocess.run(
        ws.train_cmd(name, ws.reference_dataset), env=ws.env(), capture_output=True, text=True, timeout=1800
    )
    outcomes.append(_check_finished_run(ws, run_dir, whole, p.returncode, "final resume", p.stderr[-800:]))
    kills = [o for o in outcomes if o.case.startswith("kill")]
    lost = max([o.lost for o in kills] + [0])
    return GroupResult(
        "train",
        "kill -9 during `python -m rgbs_jax.train`",
        outcomes,
        lost=f"at most {lost:.0f} steps (save interval {ws.save_every}); {in_save} of {len(kills)} kills hit a "
        f"checkpoint save",
        checked=f"every committed checkpoint loads (checksums), the run resumes; each finished chain of "
        f"resumes has the train state at step {ws.train_steps} and every step's loss of an "
        f"uninterrupted run, bit for bit",
        seconds=time.perf_counter() - t_start,
    )
