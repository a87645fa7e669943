"""The fault suite: kills, damaged files, bad runtime inputs and physics faults, with figures.

`python -m rgbs_jax.faults` runs five groups of trials on the CPU in a scratch directory and prints
one table (trials, failures, what was lost); `--only` picks groups, `--quick` runs fewer trials
(the slow pytest marker runs that). The groups and what each trial checks:

* `collect` (kills.py): `python -m rgbs_jax.collect` SIGKILLed after a random delay, then resumed
  by the next trial. After every kill the store must open, hold every episode it had committed
  before the kill, and hold them byte-identical to an uninterrupted collection with the same seeds
  (no duplicate, no corrupted episode); the episode being written may be lost. A chain of resumes
  that finishes must equal the uninterrupted collection byte for byte; the trials then go on over a
  fresh store until N kills have happened.
* `train` (kills.py): `python -m rgbs_jax.train` SIGKILLed at random moments of training (also
  during checkpoint saves), then resumed. Every committed checkpoint must load, at most one save
  interval of steps may be lost, and each finished chain of resumes must have an uninterrupted
  run's train state and per-step losses, bit for bit.
* `files` (damage.py): truncated, bit-flipped and wrong-version copies of a dataset, a checkpoint,
  normalizer.json, config.json, calibration.json and policy.rgbs, and writes that hit a file size
  limit (a full disk). Each damaged file must be refused with an error naming it, or repaired;
  loading it silently wrong is a failure. After a failed write the previous state must load.
* `inputs` (inputs.py): bad observations to `runtime.load(...).act(...)`: refused with the field
  named, or handled as documented; never a NaN action.
* `physics` (physics.py): NaN actions, NaN states, contact-buffer overflow and solver-limited steps
  in a batch of worlds: reported per world, and the other worlds' results equal a clean run's.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class Outcome:
    """One trial: `case` names it, `ok` says whether it passed, `lost` what it cost."""

    case: str
    ok: bool
    detail: str = ""
    lost: float = 0.0


@dataclasses.dataclass
class GroupResult:
    """The trials of one group, with a one-line summary of what was lost and checked."""

    name: str
    fault: str
    outcomes: list[Outcome]
    lost: str
    checked: str
    seconds: float = 0.0

    @property
    def failures(self) -> list[Outcome]:
        return [o for o in self.outcomes if not o.ok]


def format_table(groups: list[GroupResult]) -> str:
    """The suite's markdown table, one row per group."""
    rows = ["| fault | trials | failures | lost | checked | time |", "|---|---:|---:|---|---|---:|"]
    for g in groups:
        rows.append(
            f"| {g.fault} | {len(g.outcomes)} | {len(g.failures)} | {g.lost} | {g.checked} | {g.seconds:.0f} s |"
        )
    return "\n".join(rows)


def format_failures(groups: list[GroupResult]) -> str:
    lines = []
    for g in groups:
        for o in g.failures:
            lines.append(f"- {g.name}: {o.case}: {o.detail}")
    return "\n".join(lines)
