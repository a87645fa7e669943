"""Orbax checkpoints of a training run, retention (last k + best) and loading a trained policy.

Run directory layout (written by `rgbs_jax.train`):

    <run_dir>/config.json            resolved TrainConfig (`TrainConfig.to_dict`)
    <run_dir>/normalizer.json        the dataset Normalizer (`Normalizer.to_dict`)
    <run_dir>/checkpoints/<step>/    one orbax checkpoint per save, step-numbered:
        train_state/                   the whole TrainState (params, optimiser state, EMA, RNG,
                                       step) for bit-for-bit --resume
        ema_variables/                 the EMA policy variables {"fusion": ..., "head": ...}, the
                                       ones evaluation and export use (plain nested dicts)
        config/metadata                the resolved config (JSON), as config.json
        normalizer/metadata            the normalizer (JSON), as normalizer.json
        meta/metadata                  {"step", "loss", "success" (or null)}
        checksums.json                 sha256 of every other file of the step directory, written
                                       once orbax has committed the step
    <run_dir>/metrics.csv, tb/       training metrics (rgbs_jax.metrics)
    <run_dir>/eval/                  evaluation outputs (rgbs_jax.evaluate)
    <run_dir>/policy.rgbs            exported artifact (rgbs_jax.export, when present)

A step directory is self-contained: `load_policy(<run_dir>/checkpoints/<step>)` works on a copy of
it alone. Orbax writes each checkpoint into a temporary directory and renames it when complete, so a
SIGKILL during a save leaves the previous checkpoints intact; unfinished temporaries are ignored
(and cleaned) by the next `CheckpointManager`. Retention deletes old checkpoints only after the new
one is committed: the last `keep` steps plus the best by `best_by` ("loss": lowest, "success":
highest) are kept.

Every load (`load_policy`, `restore_train_state`) first checks the step directory against its
`checksums.json` and refuses a missing, truncated or altered file with a `CheckpointError` naming
it (orbax itself does not checksum array data: a flipped bit in a chunk would load). A step without
`checksums.json` (written before checksums existed, or a kill between orbax's commit and the
checksum file) is complete as far as orbax is concerned and loads with a warning that it is
unverified.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

CHECKPOINT_DIR = "checkpoints"
CHECKSUMS = "checksums.json"
FORMAT_VERSION = 2  # of checksums.json (2: the first; 1 was a step directory without it)

_log = logging.getLogger(__name__)


class CheckpointError(ValueError):
    """A checkpoint file is missing, damaged or of an unknown version (the message names it)."""


@dataclasses.dataclass(frozen=True)
class LoadedPolicy:
    """A trained policy, as `load_policy` returns it (the export module's input).

    Attributes:
      config: the resolved `rgbs_jax.config.TrainConfig` of the run.
      policy_config: `config.policy_config` (a `rgbs_jax.policy.PolicyConfig`).
      variables: EMA policy variables {"fusion": {...}, "head": {...}} (jax arrays).
      normalizer: the `rgbs_jax.data.Normalizer` of the training data.
      step: the optimiser step of the checkpoint.
      path: the step directory it was read from.
    """

    config: Any
    policy_config: Any
    variables: Any
    normalizer: Any
    step: int
    path: str

    def make_policy(self):
        """The `rgbs_jax.policy.Policy` for `variables`."""
        from rgbs_jax.policy import Policy

        return Policy(self.policy_config)


def _abs(path) -> Path:
    return Path(os.path.abspath(os.fspath(path)))


def manager(run_dir) -> ocp.CheckpointManager:
    """A synchronous CheckpointManager on `<run_dir>/checkpoints` (retention done by `prune`)."""
    opts = ocp.CheckpointManagerOptions(max_to_keep=None, enable_async_checkpointing=False, create=True)
    return ocp.CheckpointManager(_abs(run_dir) / CHECKPOINT_DIR, options=opts)


def save(
    mgr: ocp.CheckpointManager,
    step: int,
    train_state,
    ema_variables,
    config_dict: dict,
    normalizer_dict: dict,
    *,
    loss: float | None = None,
    success: float | None = None,
) -> None:
    """Writes checkpoint `step` (blocking until it is committed)."""
    meta = {
        "step": int(step),
        "loss": None if loss is None else float(loss),
        "success": None if success is None else float(success),
    }
    mgr.save(
        int(step),
        args=ocp.args.Composite(
            train_state=ocp.args.StandardSave(train_state),
            ema_variables=ocp.args.StandardSave(ema_variables),
            config=ocp.args.JsonSave(config_dict),
            normalizer=ocp.args.JsonSave(normalizer_dict),
            meta=ocp.args.JsonSave(meta),
        ),
        force=True,
    )
    mgr.wait_until_finished()
    write_checksums(Path(mgr.directory) / str(int(step)))


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def _step_files(step_dir: Path) -> list[str]:
    return sorted(
        str(p.relative_to(step_dir))
        for p in step_dir.rglob("*")
        if p.is_file() and p.name != CHECKSUMS and not p.name.endswith(".tmp")
    )


def write_checksums(step_dir) -> dict:
    """Writes `<step_dir>/checksums.json` ({relative path: sha256}) atomically; returns it."""
    step_dir = _abs(step_dir)
    sums = {rel: _file_sha256(step_dir / rel) for rel in _step_files(step_dir)}
    write_json_atomic(step_dir / CHECKSUMS, {"format_version": FORMAT_VERSION, "sha256": sums})
    return sums


def verify(step_dir) -> bool:
    """Checks a step directory against its checksums.json.

    Returns:
      True if verified, False for a step without checksums.json (loads unverified, warned).

    Raises:
      CheckpointError: a listed file is missing or its sha256 differs, a file is not listed,
        checksums.json is unreadable, or it has another format version.
    """
    step_dir = _abs(step_dir)
    path = step_dir / CHECKSUMS
    if not path.exists():
        _log.warning("checkpoint %s has no %s: loading it unverified", step_dir, CHECKSUMS)
        return False
    try:
        rec = json.loads(path.read_text())
        version, sums = rec["format_version"], rec["sha256"]
        if not isinstance(sums, dict):
            raise TypeError(f"sha256 is a {type(sums).__name__}, not an object")
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path} is damaged ({type(e).__name__}: {e})") from None
    if version != FORMAT_VERSION:
        raise CheckpointError(f"{path}: format_version={version!r}; this code reads {FORMAT_VERSION}")
    for rel, want in sums.items():
        f = step_dir / rel
        if not f.is_file():
            raise CheckpointError(f"checkpoint file {f} is missing (listed in {path})")
        got = _file_sha256(f)
        if got != want:
            raise CheckpointError(
                f"checkpoint file {f} is damaged: sha256 {got[:12]}... differs from {want[:12]}... recorded in {path}"
            )
    extra = sorted(set(_step_files(step_dir)) - set(sums))
    if extra:
        raise CheckpointError(f"checkpoint {step_dir} has files that {path} does not list: {extra[:5]}")
    return True


def read_meta(step_dir) -> dict:
    return _read_json(_abs(step_dir) / "meta" / "metadata")


def read_config_dict(step_dir) -> dict:
    """The resolved config (JSON dict) stored in a step directory."""
    return _read_json(_abs(step_dir) / "config" / "metadata")


def read_normalizer_dict(step_dir) -> dict:
    """The normalizer (JSON dict) stored in a step directory."""
    return _read_json(_abs(step_dir) / "normalizer" / "metadata")


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint file {path} is missing") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint file {path} is not valid JSON ({e})") from None


def prune(mgr: ocp.CheckpointManager, keep: int, best_by: str = "loss") -> list[int]:
    """Deletes all but the last `keep` checkpoints and the best one; returns the kept steps."""
    steps = sorted(mgr.all_steps())
    if not steps:
        return []
    keep_set = set(steps[-keep:])
    best = best_step(mgr.directory, best_by)
    if best is not None:
        keep_set.add(best)
    for s in steps:
        if s not in keep_set:
            # uncommit first (one unlink), so that a kill during the deletion leaves a directory
            # that no loader takes for a checkpoint; the next prune deletes the rest
            meta = Path(mgr.directory) / str(s) / "meta" / "metadata"
            if meta.exists():
                meta.unlink()
            mgr.delete(s)
    return sorted(keep_set)


def best_step(run_or_ckpt_dir, best_by: str = "loss") -> int | None:
    """The step with the lowest loss (best_by="loss") or highest success; None if none recorded."""
    d = _abs(run_or_ckpt_dir)
    if (d / CHECKPOINT_DIR).is_dir():
        d = d / CHECKPOINT_DIR
    scored = []
    for s in _committed_steps(d):
        m = read_meta(d / str(s))
        v = m.get("loss" if best_by == "loss" else "success")
        if v is not None:
            scored.append((v if best_by == "loss" else -v, s))
    return min(scored)[1] if scored else None


def _committed_steps(ckpt_dir: Path) -> list[int]:
    if not ckpt_dir.is_dir():
        return []
    out = []
    for p in ckpt_dir.iterdir():
        if p.name.isdigit() and (p / "meta" / "metadata").is_file() and (p / "ema_variables").is_dir():
            out.append(int(p.name))
    return sorted(out)


def committed_steps(run_dir) -> list[int]:
    """The committed checkpoint steps of a run directory, in order."""
    return _committed_steps(_abs(run_dir) / CHECKPOINT_DIR)


def latest_step(run_dir) -> int | None:
    steps = _committed_steps(_abs(run_dir) / CHECKPOINT_DIR)
    return steps[-1] if steps else None


def restore_train_state(mgr: ocp.CheckpointManager, step: int, target, check: bool = True):
    """The TrainState of checkpoint `step`, with `target`'s structure, dtypes and shardings
    (checked against its checksums first unless `check` is False: the caller verified it)."""
    if check:
        verify(Path(mgr.directory) / str(int(step)))
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, target)
    out = mgr.restore(int(step), args=ocp.args.Composite(train_state=ocp.args.StandardRestore(abstract)))
    return out["train_state"]


def _step_dir(run_or_step_dir, step: int | None, which: str) -> Path:
    d = _abs(run_or_step_dir)
    if (d / "ema_variables").is_dir() and (d / "meta").is_dir():
        return d
    if not (d / CHECKPOINT_DIR).is_dir():
        raise FileNotFoundError(
            f"{d} is neither a run directory (no {CHECKPOINT_DIR}/) nor a checkpoint step directory (no ema_variables/)"
        )
    if step is None:
        step = (
            best_step(d, "success" if which == "best_success" else "loss")
            if which.startswith("best")
            else latest_step(d)
        )
        if which == "best_success" and step is None:
            step = latest_step(d)
    if step is None:
        raise FileNotFoundError(f"run directory {d} has no committed checkpoint")
    out = d / CHECKPOINT_DIR / str(step)
    if not (out / "ema_variables").is_dir():
        raise FileNotFoundError(
            f"no checkpoint for step {step} in {d / CHECKPOINT_DIR} (have {_committed_steps(d / CHECKPOINT_DIR)})"
        )
    return out


def load_policy(run_or_step_dir, step: int | None = None, which: str = "latest") -> LoadedPolicy:
    """Loads a trained policy for evaluation or export.

    Args:
      run_or_step_dir: a run directory (`<runs>/<name>`) or one of its step directories
        (`<run>/checkpoints/<step>`, also a copy of it elsewhere).
      step: the step to load from a run directory (None: chosen by `which`).
      which: "latest", "best" (lowest loss) or "best_success" (highest eval success; falls back to
        the latest).

    Returns:
      LoadedPolicy(config, policy_config, variables (EMA), normalizer, step, path).
    """
    from rgbs_jax.config import TrainConfig
    from rgbs_jax.data.normalizer import Normalizer

    if which not in ("latest", "best", "best_success"):
        raise ValueError(f"which must be 'latest', 'best' or 'best_success', got {which!r}")
    sd = _step_dir(run_or_step_dir, step, which)
    verify(sd)
    config = TrainConfig.from_dict(read_config_dict(sd))
    normalizer = Normalizer.from_dict(read_normalizer_dict(sd))
    variables = ocp.StandardCheckpointer().restore(sd / "ema_variables")
    variables = jax.tree_util.tree_map(jax.numpy.asarray, variables)
    meta = read_meta(sd)
    return LoadedPolicy(
        config=config,
        policy_config=config.policy_config,
        variables=variables,
        normalizer=normalizer,
        step=int(meta["step"]),
        path=str(sd),
    )


def write_json_atomic(path, obj) -> None:
    """JSON file written to a temp name, fsynced and renamed (never half-written)."""
    path = _abs(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True, default=_np_default)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _np_default(x):
    if isinstance(x, (np.generic,)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")
