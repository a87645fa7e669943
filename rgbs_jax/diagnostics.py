"""Open-loop diagnostics where touch decides the action: `python -m rgbs_jax.diagnostics RUN_DIR`.

The touch-correcting expert (`experts.pick_place.make_touch_script`) decides from touch alone at
one moment of each grasp attempt: the last step of `feel` (the hand half closed on the cube). It
either accepts the grasp (the hand goes on closing, then lifts) or corrects (the hand reopens,
shifts and grasps again). The dataset's per-frame `correction` flag is 1 from a correction
decision until the next accepted grasp, when the hand is open or moving and mostly holds no
contact, so the touch effect on correction frames is ~0 whatever the policy; the frames where
touch decides are the few BEFORE a decision, while the hand holds the cube.

Decision frames are derived from the stored actions (no new data): the hand command moves on the
line between the expert's open hand and its feel pose (`DecisionSpec`), along which
p = (hand - open) . (feel - open) / |feel - open|^2 is 0 open, 1 at the feel pose (and 2 closed:
the feel pose is half-way). The scripted phases interpolate with smoothstep S(x) = x^2 (3 - 2x) of
(timer + 1) / duration (`experts.script`), so

- an ACCEPT decision is the frame whose hand command is exactly the feel pose, reached from the
  open side (the feel's last step; the release passes p = 1 too, but from the closed side);
- a CORRECT decision is the frame at which the hand starts leaving the feel pose towards the open
  hand: the `reopen` phase of n steps starts from the feel pose, so this frame and the next two
  are 1 - p = S(1/n), S(2/n), S(3/n) for one integer n >= 3 (three points: a feel's rising end
  followed by a reopen cannot match them).

Checked against the stored `correction` flags (which the expert's state machine writes): 1 at
every correct decision, 0 at every accept, every 0 -> 1 onset is a correct decision and every
1 -> 0 offset an accept (a dataset that disagrees is refused, naming the episode). An accept after
`max_corrections` corrections is forced (the expert may not correct again): touch did not decide
it, and it is counted apart ("forced_accept").

Decision windows: the windows whose current frame t (the last observed one) lies in
(t_d - before, t_d] for a decision frame t_d of the same episode and whose observed frames hold a
contact; `before` defaults to the policy's n_action_steps, the windows whose executed chunk holds
the decision step (8 in the CPU and GPU presets, T_o = 2). Their touch effect and open-loop error
(with the mean-action and hold-the-last-action baselines) are measured by
`training.open_loop.make_open_loop_error`'s per-window outputs; `OpenLoop` logs them during training
(`val/touch_effect_decision_{correct,accept}_<split>` ...), this module's CLI for a finished run.

What the image encoder passes on (`encoder_dependence`, on the same "all" windows): its output
units alive (positive for at least one image; a ReLU unit at 0 for every image is dead and gets no
gradient), and how much its output changes when the RGB or the saliency input is zeroed: a policy
whose encoder output hardly changes without the RGB is blind, one whose output does not change
without the saliency cannot read touch through it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from collections.abc import Callable, Mapping

import numpy as np


@dataclasses.dataclass(frozen=True)
class DecisionSpec:
    """Where a touch expert decides from touch, in terms of its hand commands.

    Attributes:
      open_hand: (16,) the open hand joint targets [rad] (the reopen phase's target).
      feel_hand: (16,) the half-closed hand at which the grasp is judged [rad].
      max_corrections: corrections allowed per episode (an accept after that many is forced).
    """

    open_hand: np.ndarray
    feel_hand: np.ndarray
    max_corrections: int


def _pick_place_spec() -> DecisionSpec:
    from rgbs_jax.experts import pick_place as pp  # pylint: disable=import-outside-toplevel

    return DecisionSpec(
        open_hand=np.asarray(pp.OPEN, np.float64),
        feel_hand=np.asarray(pp.FEEL, np.float64),
        max_corrections=int(pp.MAX_CORRECTIONS),
    )


# task -> the DecisionSpec of its touch expert (`experts.registry.TOUCH_SCRIPTS`)
DECISION_SPECS: dict[str, Callable[[], DecisionSpec]] = {"pick_place": _pick_place_spec}
HAND = slice(6, 22)  # the hand's joint targets in a (22,) action
TOL = 1e-4  # on the hand command [rad] and on p (float32 storage: ~1e-7 rad)
MAX_REOPEN_STEPS = 256


def decision_spec(task: str) -> DecisionSpec:
    if task not in DECISION_SPECS:
        raise ValueError(
            f"task {task!r} has no touch expert whose decisions are known; known: {sorted(DECISION_SPECS)}"
        )
    return DECISION_SPECS[task]()


def smoothstep(x):
    """The scripted phases' interpolation S(x) = x^2 (3 - 2x) on [0, 1] (`experts.script`)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def feel_closure(hand: np.ndarray, spec: DecisionSpec) -> np.ndarray:
    """(T,) p of the (T, 16) hand commands: 0 at the open hand, 1 at the feel pose (module doc)."""
    d = spec.feel_hand - spec.open_hand
    return (np.asarray(hand, np.float64) - spec.open_hand) @ d / (d @ d)


def episode_decisions(actions: np.ndarray, spec: DecisionSpec, tol: float = TOL) -> dict:
    """The decision frames of one episode (frame indices in the episode, ascending).

    Args:
      actions: (T, 22) the episode's actions (commanded joint targets, rad).
      spec: the expert's `DecisionSpec`.

    Returns {"correct": (k,), "accept": (m,), "forced_accept": (f,)} int arrays: the frames at
    which the expert decided to correct, accepted a grasp it could still have corrected, and
    accepted one because its corrections had run out (module docstring).
    """
    actions = np.asarray(actions, np.float64)
    if actions.ndim != 2 or actions.shape[1] != 22:
        raise ValueError(f"actions must have shape (T, 22), got {actions.shape}")
    hand = actions[:, HAND]
    p = feel_closure(hand, spec)
    T = p.shape[0]
    rising_into = np.zeros(T, bool)
    rising_into[1:] = p[:-1] < p[1:] - tol
    at_feel = np.max(np.abs(hand - spec.feel_hand), axis=1) < tol
    accepts = np.flatnonzero(at_feel & rising_into)
    # reopen starts: 1 - p = S(k/n), k = 1, 2, 3, at frames t, t+1, t+2 for one n >= 3, and the hand
    # on the open-feel line
    n = np.arange(3, MAX_REOPEN_STEPS + 1, dtype=np.float64)
    u = 1.0 - p
    on_line = np.max(np.abs(hand - (spec.feel_hand + u[:, None] * (spec.open_hand - spec.feel_hand))), axis=1) < tol
    corrects = []
    for t in range(T - 2):
        if not (on_line[t] and 0.0 < u[t] < 1.0):
            continue
        match = np.ones_like(n, bool)
        for k in range(3):
            match &= np.abs(u[t + k] - smoothstep(np.minimum((k + 1) / n, 1.0))) < tol
        if match.any():
            corrects.append(t)
    corrects = np.asarray(corrects, np.int64)
    before = np.searchsorted(corrects, accepts)  # corrections taken before each accept
    forced = before >= spec.max_corrections
    return {
        "correct": corrects,
        "accept": accepts[~forced].astype(np.int64),
        "forced_accept": accepts[forced].astype(np.int64),
    }


def check_against_correction(decisions: dict, correction: np.ndarray, episode: int = 0) -> None:
    """Refuses (ValueError naming `episode`) decisions the stored per-frame `correction` flags of
    the episode contradict (module docstring)."""
    c = np.asarray(correction).astype(np.int64).reshape(-1)
    onsets = np.flatnonzero(np.diff(np.concatenate([[0], c])) == 1)
    offsets = np.flatnonzero(np.diff(c) == -1) + 1
    accepts = np.concatenate([decisions["accept"], decisions["forced_accept"]])
    problems = []
    zero = decisions["correct"][c[decisions["correct"]] != 1]
    if zero.size:
        problems.append(f"correction is 0 at correct decisions {zero.tolist()}")
    if np.any(c[accepts] != 0):
        problems.append(f"correction is 1 at accepts {accepts[c[accepts] != 0].tolist()}")
    if not np.isin(onsets, decisions["correct"]).all():
        problems.append(
            f"correction onsets {onsets.tolist()} are not all correct decisions {decisions['correct'].tolist()}"
        )
    if not np.isin(offsets, accepts).all():
        problems.append(f"correction ends {offsets.tolist()} are not all accepts {accepts.tolist()}")
    if problems:
        raise ValueError(
            f"episode {episode}: the decisions derived from the hand commands disagree "
            f"with the stored correction flags: " + "; ".join(problems)
        )


def dataset_decisions(
    actions: np.ndarray, episode_ends: np.ndarray, spec: DecisionSpec, correction: np.ndarray | None = None
) -> dict:
    """`episode_decisions` of every episode, as global frame indices {"correct", "accept",
    "forced_accept"}, each checked against `correction` (N,) when given."""
    ends = np.asarray(episode_ends, np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    out = {k: [] for k in ("correct", "accept", "forced_accept")}
    for e, (s, t) in enumerate(zip(starts, ends)):
        dec = episode_decisions(actions[s:t], spec)
        if correction is not None:
            check_against_correction(dec, correction[s:t], e)
        for k, v in dec.items():
            out[k].append(v + s)
    return {k: np.concatenate(v).astype(np.int64) if v else np.zeros(0, np.int64) for k, v in out.items()}


def decision_windows(
    window_episode: np.ndarray,
    window_start: np.ndarray,
    episode_start: np.ndarray,
    episode_end: np.ndarray,
    n_obs_steps: int,
    frames: np.ndarray,
    before: int,
    contact: np.ndarray,
) -> np.ndarray:
    """Window ids (ascending) whose current frame t (global: window_start + n_obs_steps - 1)
    lies in (f - before, f] for one of the global decision `frames` f of the same episode and
    whose observed frames (clipped to the episode, as `loader.gather_windows`) hold a contact.

    Args:
      window_episode, window_start: (W,) the window tables (`loader.window_indices`).
      episode_start, episode_end: (E,) global frame range of each episode.
      frames: (k,) global decision frames; before: >= 1 frames per decision.
      contact: (N,) bool, any dense contact active at each frame.
    """
    if not isinstance(before, (int, np.integer)) or isinstance(before, bool) or before < 1:
        raise ValueError(f"before must be a positive int, got {before!r}")
    we, ws = np.asarray(window_episode, np.int64), np.asarray(window_start, np.int64)
    s, e = np.asarray(episode_start, np.int64)[we], np.asarray(episode_end, np.int64)[we]
    current = ws + n_obs_steps - 1
    frames = np.sort(np.asarray(frames, np.int64))
    # the first decision frame at or after each window's current frame
    k = np.searchsorted(frames, current)
    nxt = frames[np.minimum(k, frames.size - 1)] if frames.size else np.zeros_like(current)
    near = (k < frames.size) & (nxt - current < before) & (nxt < e)  # nxt >= current >= s
    obs = np.clip(ws[:, None] + np.arange(n_obs_steps)[None], s[:, None], e[:, None] - 1)
    touched = np.asarray(contact, bool)[obs].any(axis=1)
    return np.flatnonzero(near & touched).astype(np.int32)


def _host(x) -> np.ndarray:
    """A (replicated) device array on the host: its local copy when other processes hold the
    rest of a multi-process mesh (`training.step.replicate`)."""
    if not getattr(x, "is_fully_addressable", True):
        x = x.addressable_data(0)
    return np.asarray(x)


def dd_decisions(dd, spec: DecisionSpec) -> dict:
    """`dataset_decisions` of a `loader.DeviceDataset` holding the touch expert's "correction"
    array, checked against it."""
    if "correction" not in dd.data:
        raise ValueError(
            "the dataset has no per-frame 'correction' array: it was not collected by a touch-correcting expert"
        )
    return dataset_decisions(_host(dd.data["action"]), _host(dd.episode_end), spec, _host(dd.data["correction"]))


def dd_decision_windows(dd, spec: DecisionSpec, before: int | None = None, decisions: dict | None = None) -> dict:
    """{"correct", "accept"} decision window ids of a `loader.DeviceDataset` holding the touch
    expert's "correction" array, `before` defaulting to dd.n_action_steps; `decisions` its
    `dd_decisions` (derived here when not given)."""
    dec = dd_decisions(dd, spec) if decisions is None else decisions
    before = dd.n_action_steps if before is None else before
    ends = _host(dd.episode_end)
    contact = _host(dd.data["contact_mask"]).reshape(ends[-1], -1).any(axis=1)
    tables = (_host(dd.window_episode), _host(dd.window_start), _host(dd.episode_start), ends, dd.n_obs_steps)
    return {k: decision_windows(*tables, dec[k], before, contact) for k in ("correct", "accept")}


def decision_gap(
    actions: np.ndarray,
    episode_start: np.ndarray,
    episode_end: np.ndarray,
    correct: np.ndarray,
    accept: np.ndarray,
    n_obs_steps: int,
    horizon: int,
    before: int,
) -> float:
    """The scale of what touch decides: mean |C - A| over the window positions and action
    dimensions, where C (A) is the demonstrations' action window (`loader.gather_windows`' frames,
    normalized `actions` (N, D)) averaged over the correct (accept) decision frames, for each
    current frame 0 .. before - 1 steps before the decision (then averaged over those). A policy
    that told the two apart from touch alone would change its actions by about this much when
    touch is removed; nan if either set is empty."""
    correct, accept = np.asarray(correct, np.int64), np.asarray(accept, np.int64)
    if correct.size == 0 or accept.size == 0:
        return float("nan")
    starts, ends = np.asarray(episode_start, np.int64), np.asarray(episode_end, np.int64)
    actions = np.asarray(actions, np.float64)

    def mean_windows(frames):
        e = np.searchsorted(ends, frames, side="right")  # the episode of each frame
        k = np.arange(before)[:, None, None]  # current = frame - k
        pos = frames[None, :, None] - k - (n_obs_steps - 1) + np.arange(horizon)[None, None]
        idx = np.clip(pos, starts[e][None, :, None], ends[e][None, :, None] - 1)
        return actions[idx].mean(axis=1)  # (before, horizon, D)

    return float(np.mean(np.abs(mean_windows(correct) - mean_windows(accept))))


def decision_batch(dd, spec: DecisionSpec, n: int, seed: int, before: int | None = None):
    """(ids (n,) int32, {"correct": (n,) bool, "accept": (n,) bool}) of up to `n` decision windows
    of `dd` (`dd_decision_windows`), a seeded choice that gives each set half of `n` and the
    other set what one of them lacks (the rest of the ids padding), or (None, None) if `dd` has
    none. The trainer's open-loop metrics measure them in one batch (`training.open_loop.OpenLoop`)."""
    sets = dd_decision_windows(dd, spec, before)
    c, a = sets["correct"].size, sets["accept"].size
    take = {"correct": min(c, max(n // 2, n - a)), "accept": min(a, max(n - n // 2, n - c))}
    rng = np.random.default_rng(seed)
    chosen = [np.sort(rng.choice(sets[k], take[k], replace=False)) for k in ("correct", "accept")]
    ids = np.concatenate(chosen).astype(np.int32)
    if ids.size == 0:
        return None, None
    full, _ = padded(ids, n)
    at = np.arange(n)
    return full, {"correct": at < take["correct"], "accept": (at >= take["correct"]) & (at < ids.size)}


def summarize(m: Mapping, mask=None) -> dict:
    """Means over the windows `mask` selects (all by default) of `training.open_loop.make_open_loop_error`'s
    per-window outputs: {"windows", "mae", "mean_mae", "hold_mae"} and, for a policy that reads
    touch, "touch_effect" over those of them with a contact ("contact_windows"; nan if none)."""
    mae = np.asarray(m["window_mae"], np.float64)
    mask = np.ones(mae.shape, bool) if mask is None else np.asarray(mask, bool)
    n = int(mask.sum())
    mean = lambda x: float(np.mean(np.asarray(x, np.float64)[mask])) if n else float("nan")  # noqa: E731
    out = {
        "windows": n,
        "mae": mean(mae),
        "mean_mae": mean(m["window_mean_mae"]),
        "hold_mae": mean(m["window_hold_mae"]),
    }
    if "window_effect" in m:
        c = mask & np.asarray(m["window_contact"], bool)
        out["contact_windows"] = int(c.sum())
        out["touch_effect"] = float(np.mean(np.asarray(m["window_effect"], np.float64)[c])) if c.any() else float("nan")
    return out


def padded(ids: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(ids padded to a multiple of n by repeating its first entry, valid mask): fixed-size
    batches for one compiled program."""
    ids = np.asarray(ids, np.int32)
    total = max(n, -(-ids.size // n) * n)
    out = np.full(total, ids[0] if ids.size else 0, np.int32)
    out[: ids.size] = ids
    return out, np.arange(total) < ids.size


def measure(fn, variables, dd, normalizer, ids: np.ndarray, mean, rng, batch: int) -> dict:
    """`summarize` of `fn` (`training.open_loop.make_open_loop_error`) over all `ids`, in batches of `batch`
    windows (the last padded; every batch drawn with the same key)."""
    import jax  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    if ids.size == 0:
        return {"windows": 0}
    full, valid = padded(ids, batch)
    parts = []
    for i in range(0, full.size, batch):
        m = jax.device_get(fn(variables, dd, normalizer, jnp.asarray(full[i : i + batch]), mean, rng))
        parts.append({k: np.asarray(v) for k, v in m.items() if k.startswith("window_")})
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return summarize(cat, valid)


IMAGE_INPUTS = ("rgb", "saliency")  # the image encoders' inputs that `encoder_dependence` zeroes


def encoder_dependence(fusion, fusion_variables, obs: Mapping) -> dict:
    """The image encoders' output features (`models.fusion.encode_with_image_features`: after the
    ReLU, or the Linear itself with feature_activation "none") over a batch of observations:
    {"units", "alive_units" (units positive for at least one sample, `fusion.alive_units`),
    "positive_fraction"} and, for each of `IMAGE_INPUTS` in `obs`, "change_without_<input>": the
    mean |features - features with that input zeroed| (0 for an input the fusion does not read).
    {} for a fusion without an image encoder."""
    import jax  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    from rgbs_jax.models.fusion import alive_units, encode_with_image_features  # pylint: disable=import-outside-toplevel

    encode = jax.jit(lambda v, o: encode_with_image_features(fusion, v, o)[1])  # one program for all passes

    def features(o):
        return [np.asarray(f, np.float64) for f in encode(fusion_variables, o)]

    base = features(obs)
    if not base:
        return {}
    alive, units = alive_units(base)
    out = {
        "units": units,
        "alive_units": int(alive),
        "positive_fraction": float(np.mean(np.concatenate([(f > 0).ravel() for f in base]))),
    }
    for key in IMAGE_INPUTS:
        if key in obs:
            zeroed = features({**obs, key: jnp.zeros_like(obs[key])})
            out[f"change_without_{key}"] = float(
                np.mean(np.concatenate([np.abs(a - b).ravel() for a, b in zip(base, zeroed)]))
            )
    return out


def run_diagnostics(
    run_dir: str,
    *,
    dataset: str | None = None,
    step: int | None = None,
    windows: int = 256,
    before: int | None = None,
    batch: int = 64,
    seed: int = 0,
) -> dict:
    """The open-loop diagnostics of a trained run (its EMA weights, `step` or the latest) on its
    dataset's training and held-out episodes: per split, "all" (`windows` seeded windows, as the
    trainer's open-loop error), "decision_correct", "decision_accept" (every decision window, see
    the module docstring), each a `summarize` dict, plus "decisions" (counts) and "decision_gap"
    (`decision_gap`), the decision entries only for a touch expert's dataset; and the settings."""
    import jax  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    from rgbs_jax import checkpoint as ckpt  # pylint: disable=import-outside-toplevel
    from rgbs_jax import train as T  # pylint: disable=import-outside-toplevel
    from rgbs_jax.data.loader import gather_windows  # pylint: disable=import-outside-toplevel
    from rgbs_jax.policy import Policy  # pylint: disable=import-outside-toplevel

    loaded = ckpt.load_policy(run_dir, step=step)
    cfg = loaded.config
    path = dataset or cfg.dataset_path
    if not os.path.exists(os.path.join(path, "zarr.json")):
        raise FileNotFoundError(f"dataset {path!r} of run {run_dir} is missing (pass --dataset)")
    ds, normalizer, dd = T.load_data(cfg, path, loaded.normalizer)
    # a dataset of the perfect-aim expert (or of a task without a touch expert) has no decisions:
    # only the "all" windows are measured
    spec = decision_spec(cfg.task) if cfg.task in DECISION_SPECS and "correction" in dd.data else None
    before = dd.n_action_steps if before is None else int(before)
    fn = T.make_open_loop_error(cfg)
    policy = Policy(cfg.policy_config)
    mean = T.mean_action(dd, normalizer)
    rng = jax.random.PRNGKey(cfg.train.seed + 7)  # the trainer's open-loop key (`OpenLoop`)
    out = {
        "run_dir": os.path.abspath(run_dir),
        "step": loaded.step,
        "dataset": path,
        "fusion": cfg.policy.fusion,
        "head": cfg.policy.head,
        "before": before,
        "n_obs_steps": dd.n_obs_steps,
        "n_action_steps": dd.n_action_steps,
        "splits": {},
    }
    splits = {"train": dd}
    heldout = T.heldout_dataset(cfg, ds)
    if heldout is not None:
        splits["heldout"] = heldout
    for j, (name, d) in enumerate(splits.items()):
        ends = np.asarray(d.episode_end)
        ids_all = T.open_loop_window_ids(d, min(windows, d.num_windows), cfg.train.seed + j)
        res = {
            "episodes": int(ends.size),
            "all": measure(fn, loaded.variables, d, normalizer, ids_all, mean, rng, batch),
        }
        obs = T.batch_from_windows(gather_windows(d, jnp.asarray(ids_all), normalizer), cfg, rng, train=False)["obs"]
        res["encoder"] = encoder_dependence(policy.fusion, loaded.variables["fusion"], obs)
        if spec is not None:
            dec = dd_decisions(d, spec)
            sets = dd_decision_windows(d, spec, before, dec)
            norm = np.asarray(normalizer.normalize("action", jnp.asarray(d.data["action"])))
            res["decisions"] = {k: int(v.size) for k, v in dec.items()}
            res["decision_gap"] = decision_gap(
                norm, np.asarray(d.episode_start), ends, dec["correct"], dec["accept"], d.n_obs_steps, d.horizon, before
            )
            for k, ids in sets.items():
                res[f"decision_{k}"] = measure(fn, loaded.variables, d, normalizer, ids, mean, rng, batch)
        out["splits"][name] = res
    return out


def format_report(res: dict) -> str:
    """A few lines per split: windows, open-loop MAE against the baselines, touch effect."""
    lines = [
        f"{res['run_dir']} step {res['step']} ({res['head']} + {res['fusion']}); decision windows: "
        f"current frame within {res['before']} frames up to a decision, with a contact"
    ]
    lines.append(
        f"{'split':8s} {'windows':24s} {'n':>5s} {'mae':>7s} {'mean':>7s} {'hold':>7s} "
        f"{'touch_eff':>10s} {'n_contact':>9s}"
    )
    for split, r in res["splits"].items():
        if "decisions" not in r:
            lines.append(f"{split}: {r['episodes']} episodes; no touch-expert decisions in its dataset")
        else:
            d = r["decisions"]
            lines.append(
                f"{split}: {r['episodes']} episodes, decisions: {d['correct']} correct, "
                f"{d['accept']} accept, {d['forced_accept']} forced accept; the demonstrations' "
                f"mean windows before a correction and before an accept differ by "
                f"{r['decision_gap']:.4f} (MAE)"
            )
        for k in ("all", "decision_correct", "decision_accept"):
            if k not in r:
                continue
            m = r[k]
            if not m.get("windows"):
                lines.append(f"{split:8s} {k:24s} {0:5d}")
                continue
            eff = (
                f"{m['touch_effect']:10.5f} {m['contact_windows']:9d}"
                if "touch_effect" in m
                else f"{'-':>10s} {'-':>9s}"
            )
            lines.append(
                f"{split:8s} {k:24s} {m['windows']:5d} {m['mae']:7.4f} {m['mean_mae']:7.4f} {m['hold_mae']:7.4f} {eff}"
            )
        enc = r.get("encoder")
        if enc:
            changes = ", ".join(
                f"without {k} {enc[f'change_without_{k}']:.4g}" for k in IMAGE_INPUTS if f"change_without_{k}" in enc
            )
            lines.append(
                f"{split}: image encoder {enc['alive_units']} / {enc['units']} output units alive "
                f"(positive fraction {enc['positive_fraction']:.3f}); its output changes by {changes}"
            )
    return "\n".join(lines)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m rgbs_jax.diagnostics",
        description="Open-loop touch effect and action error of a trained run "
        "on the windows where the touch expert decides (accept or "
        "correct), beside all windows, with the mean-action and "
        "hold-the-last-action baselines.",
    )
    p.add_argument("run_dir", help="a run directory (<runs>/<name>) or a checkpoint step directory")
    p.add_argument("--dataset", help="the dataset (default: the run's data.dataset / default path)")
    p.add_argument("--step", type=int, help="checkpoint step (default: the latest)")
    p.add_argument("--windows", type=int, default=256, help="windows of the 'all' set per split (256)")
    p.add_argument("--before", type=int, help="frames per decision (default: n_action_steps)")
    p.add_argument("--batch", type=int, default=64, help="windows per compiled batch (64)")
    p.add_argument("--json", help="also write the results to this JSON file")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    for name in ("windows", "batch"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1, got {getattr(args, name)}")
    res = run_diagnostics(
        args.run_dir, dataset=args.dataset, step=args.step, windows=args.windows, before=args.before, batch=args.batch
    )
    print(format_report(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
