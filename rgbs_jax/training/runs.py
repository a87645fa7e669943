"""The run set: K >= 1 runs of one config that differ only in train.seed (and the name), trained
together as one state (`RunSet`'s layout: a leading run axis for K > 1). One run is K = 1;
`seed_configs` makes the K of `--seeds`. `RunSet.open` owns the run directories before training: moving one aside (`fresh`),
the resume checks (the stored config against the requested one, the step all runs committed) and
the side files (config.json, provenance.json, normalizer.json); `restore` puts the checkpoints of
that step back into the stacked state."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time

import jax

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import provenance
from rgbs_jax.config import TrainConfig, config_diffs, resolve_stored
from rgbs_jax.data.normalizer import Normalizer
from rgbs_jax.training.state import TrainState, stack_states, unstack_state, variables_of
from rgbs_jax.training.step import replicate


def seed_configs(cfg: TrainConfig, seeds) -> list[TrainConfig]:
    """The config of each seed of `cfg`: train.seed = s and the name `<name>_seed<s>`."""
    seeds = [int(x) for x in seeds]
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"seeds must be distinct ints >= 0, at least one; got {seeds}")
    return [
        dataclasses.replace(cfg, name=f"{cfg.name}_seed{x}", train=dataclasses.replace(cfg.train, seed=x))
        for x in seeds
    ]


def read_run_json(path: str, what: str):
    """A run directory's JSON side file, or None (warned) if it is unreadable."""
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        return None
    except (ValueError, UnicodeDecodeError) as e:
        print(f"warning: {path} is damaged ({e}); it is rewritten from {what}")
        return None


def check_same_run(run_dir: str, cfg: TrainConfig, latest: int | None) -> None:
    """Refuses to resume a run whose stored config differs from `cfg` (ValueError naming fields).

    With a checkpoint, the config stored in that (checksum-verified) checkpoint is the reference
    and a damaged or edited config.json is only reported (it is rewritten); without one, a
    readable config.json is the reference."""
    path = os.path.join(run_dir, "config.json")
    side = read_run_json(path, "the latest checkpoint" if latest is not None else "the requested config")
    if latest is not None:
        step_dir = os.path.join(run_dir, ckpt.CHECKPOINT_DIR, str(latest))
        ckpt.verify(step_dir)
        old = ckpt.read_config_dict(step_dir)
        diffs = (
            []
            if side is None
            else config_diffs(side, old)
            + [
                f"{sec}.{k} is not in the checkpoint's config"
                for sec, v in side.items()
                if isinstance(v, dict)
                for k in v
                if k not in (old.get(sec) or {})
            ]
        )
        if diffs:
            print(
                f"warning: {path} differs from checkpoint {latest}'s config ({'; '.join(diffs)}); "
                f"checking against the checkpoint's, and rewriting it"
            )
    elif side is None:
        return
    else:
        old = side
    diffs = config_diffs(resolve_stored(old), cfg.to_dict())
    if diffs:
        raise ValueError(
            f"run directory {run_dir} holds a run with a different config ({'; '.join(diffs)}); "
            f"use another name, or --fresh to start over"
        )


def common_start(cfgs: list[TrainConfig], latest: list) -> int | None:
    """The step K runs resume from together: the last one committed by all (None: start over,
    also when they share none; the steps a run already holds are not written again)."""
    if len(cfgs) == 1:
        return latest[0]
    if all(x is None for x in latest):
        return None
    committed = [set(ckpt.committed_steps(c.run_dir)) for c in cfgs]
    common = set.intersection(*committed)
    if not common:  # e.g. killed between the seeds' first checkpoint writes
        where = ", ".join(f"{c.run_dir}: {sorted(s) or 'none'}" for c, s in zip(cfgs, committed))
        print(
            f"note: the seeds' run directories share no committed checkpoint step ({where}): all seeds "
            f"start over from step 0 (the checkpoints there are kept, not written again)"
        )
        return None
    return max(common)


@dataclasses.dataclass
class RunSet:
    """K >= 1 runs of one config trained as one state.

    State layout: for K > 1 one TrainState with a leading run axis of length K (`seed_states`,
    stepped by the vmap of `make_seeds_step`); for K = 1 the run's own TrainState, stepped by the
    run's own compiled step (`build` with one seed). A unit run axis would change how XLA fuses
    the step, and with it the float rounding (20 steps of the tests' tiny config: the losses
    left the single run's in the 7th digit at step 3), so one run keeps its exact program.
    `split`, `join` and `from_run_axis` are the only places that know the layout.

    Attributes:
      cfgs: the runs' configs; everything but the name and train.seed is the same for all.
      latest: each run directory's last checkpoint step before this job (None: none).
      start_step: the step all runs resume from (`common_start`; None: from scratch).
    """

    cfgs: list[TrainConfig]
    latest: list
    start_step: int | None

    @property
    def cfg(self) -> TrainConfig:
        """The first run's config (the settings all runs share)."""
        return self.cfgs[0]

    @property
    def size(self) -> int:
        return len(self.cfgs)

    @property
    def run_dirs(self) -> list[str]:
        return [c.run_dir for c in self.cfgs]

    @property
    def seeds(self) -> list[int]:
        return [c.train.seed for c in self.cfgs]

    @classmethod
    def open(cls, cfgs: list[TrainConfig], *, resume: bool, fresh: bool) -> RunSet:
        """The run set of `cfgs` ready to train: `fresh` moves existing run directories aside
        (to `<run>.old-<time>`); a directory with checkpoints is refused unless `resume`, and one
        holding another config always (`check_same_run`); config.json is (re)written and, on
        process 0, provenance.json records this job."""
        run_dirs = [c.run_dir for c in cfgs]
        if fresh:
            for run_dir in run_dirs:
                if os.path.exists(run_dir):
                    aside = f"{run_dir}.old-{time.strftime('%Y%m%d-%H%M%S')}"
                    os.replace(run_dir, aside)
                    print(f"moved the old run to {aside}")
        latest = [ckpt.latest_step(d) for d in run_dirs]
        for run_dir, last in zip(run_dirs, latest):
            if last is not None and not resume:
                raise FileExistsError(
                    f"run directory {run_dir} has checkpoints (last step {last}); resume it, or pass --fresh"
                )
        for c, last in zip(cfgs, latest):
            check_same_run(c.run_dir, c, last)
        runs = cls(cfgs=list(cfgs), latest=latest, start_step=common_start(cfgs, latest))
        for c in cfgs:
            os.makedirs(c.run_dir, exist_ok=True)
            ckpt.write_json_atomic(os.path.join(c.run_dir, "config.json"), c.to_dict())
        if jax.process_index() == 0:  # the command, commit and device of this job (provenance.json)
            provenance.record(run_dirs, "train", resumed_from=runs.start_step, seeds=runs.seeds)
        return runs

    def stored_normalizer(self) -> Normalizer | None:
        """The normalizer of the resumed checkpoints (verified; normalizer.json is a copy of it,
        reported when it differs), None when starting from scratch. ValueError when the runs'
        checkpoints hold different ones."""
        if self.start_step is None:
            return None
        stored = [
            ckpt.read_normalizer_dict(os.path.join(d, ckpt.CHECKPOINT_DIR, str(self.start_step))) for d in self.run_dirs
        ]
        if any(x != stored[0] for x in stored[1:]):
            raise ValueError(
                f"the seeds' checkpoints at step {self.start_step} hold different normalizers "
                f"(different datasets?): {self.run_dirs}"
            )
        for d in self.run_dirs:
            side = read_run_json(os.path.join(d, "normalizer.json"), f"checkpoint {self.start_step}")
            if side is not None and side != stored[0]:
                print(
                    f"warning: {d}/normalizer.json differs from checkpoint {self.start_step}'s normalizer; "
                    f"it is rewritten from the checkpoint"
                )
        return Normalizer.from_dict(stored[0])

    def write_normalizer(self, normalizer: Normalizer) -> None:
        for d in self.run_dirs:
            ckpt.write_json_atomic(os.path.join(d, "normalizer.json"), normalizer.to_dict())

    def restore(self, state: TrainState, mesh) -> TrainState:
        """`state` (stacked) with every run's checkpoint of `start_step` in its place (each
        restored into one run's structure, then stacked), or `state` itself from scratch. The
        checkpoints of `latest` were verified by `open`; a run whose latest is later is checked
        here."""
        if self.start_step is None:
            return state
        target = self.split(state)[0]
        state = replicate(
            self.join(
                [
                    ckpt.restore_train_state(m, self.start_step, target, check=self.start_step != last)
                    for m, last in zip(self.managers, self.latest)
                ]
            ),
            mesh,
        )
        ahead = [d for d, last in zip(self.run_dirs, self.latest) if last != self.start_step]
        print(
            f"resumed {', '.join(self.run_dirs)} from step {self.start_step}"
            + (f" ({', '.join(ahead)} had later checkpoints: kept)" if ahead else "")
        )
        return state

    @functools.cached_property
    def managers(self) -> list:
        """Each run's checkpoint manager (`checkpoint.manager`), made on first use."""
        return [ckpt.manager(d) for d in self.run_dirs]

    def describe(self) -> str:
        """ "K seeds (s1, s2, ...) of " for K > 1, "" for one run (the training banner)."""
        if self.size == 1:
            return ""
        return f"{self.size} seeds ({', '.join(str(s) for s in self.seeds)}) of "

    def split(self, tree) -> list:
        """Each run's part of `tree` (a state or a part of one, in this run set's layout)."""
        if self.size == 1:
            return [tree]
        return [unstack_state(tree, r) for r in range(self.size)]

    def join(self, trees: list):
        """Per-run trees (`split`'s result, or checkpoints restored one run at a time) -> this
        run set's layout."""
        return trees[0] if self.size == 1 else stack_states(trees)

    def from_run_axis(self, tree):
        """A tree with a leading run axis of length K (e.g. `pretrain_vtclip`'s) -> this layout."""
        return unstack_state(tree, 0) if self.size == 1 else tree

    def ema_variables(self, state: TrainState) -> list[dict]:
        """Each run's EMA policy variables (the weights evaluated, exported and checkpointed)."""
        return [variables_of(e, x) for e, x in zip(self.split(state.ema), self.split(state.extra))]
