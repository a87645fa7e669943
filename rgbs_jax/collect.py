"""`python -m rgbs_jax.collect --task pick_place [--episodes N] [--out DIR] [--worlds W]
[--image-size S] [--seed S] [--expert touch|perfect] [--noise-share P]`: scripted demonstrations into a dataset (rgbs_jax.data.storage).

Runs the task's scripted expert in W batched worlds with rendering and touch on, and keeps
successful episodes only until N are stored (default: the paper's counts, 53 / 32 / 25). Episode
seed s (tried in the order seed, seed + 1, ...) determines everything about that episode (the
object's initial state and the expert's noise), so a killed collection resumes: it reopens the
store, skips the committed seeds, and goes on; the writer commits each episode whole or not at all.

What is stored per control step (20 Hz) is the observation BEFORE the step and the action taken
from it: both cameras' RGB (uint8), proprioception (22), action (22), the 44 tactile readings and
the dense contacts (positions, forces, magnitudes, active mask, P = env.tactile.num_points). Per
episode: K, R, t of the cameras, the task, the seed and `init_state` = [object init (x, y) (2),
initial qpos (nq)].

The expert (`--expert`, default "touch"; `rgbs_jax.experts.registry`): the touch-correcting one
aims at a pose estimate that is noisy on a share of the episodes (`--noise-share`) and re-grasps
from what touch tells; the dataset then also stores, per step, `correction` (uint8: the expert was
in a touch correction when it chose that action) and its metadata names the expert
("expert", "aim_noise_share"). A dataset stored without "expert" in its metadata was collected by
the perfect-aim expert; appending another expert's episodes to a dataset is refused.

Trimming: an episode ends HOLD_STEPS steps after the expert has finished its script (its final
hold phase ran out), or at the episode limit, whichever comes first. It is kept if the task's
success test holds on the state after its last stored action (the object at rest in the goal).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from envs.robot import constants as rc
from envs.tasks import TASKS

HOLD_STEPS = 10  # steps kept after the expert finished (0.5 s at 20 Hz)


def default_episodes(task: str) -> int:
    """The paper's number of demonstrations of `task` (App. A)."""
    return TASKS[task].num_demos


def _collect_record(state, es, action):
    """Per-step record of a collection rollout: uint8 images inside the scan (memory)."""
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    c = state.contacts
    return {
        "rgb": jnp.round(jnp.clip(state.obs["rgb"], 0.0, 1.0) * 255.0).astype(jnp.uint8),
        "proprio": state.obs["proprio"],
        "action": action,
        "tactile": state.obs["tactile"],
        "contact_pos": c.positions,
        "contact_force": c.forces,
        "contact_mag": c.magnitudes,
        "contact_mask": c.active,
        "finished": es.finished,
        "correction": es.correcting,
    }


def episode_length(finished: np.ndarray, hold: int = HOLD_STEPS) -> int:
    """Stored length given `finished` (T,) bool per step: first finished step + 1 + hold, <= T."""
    t = finished.shape[0]
    if not finished.any():
        return t
    return min(t, int(np.argmax(finished)) + 1 + hold)


def check_out_dir(out) -> Path:
    """The dataset path, refused (ValueError naming it) if it cannot be created or written."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {str(out)!r} exists and is not a directory")
    probe = path if path.exists() else path.parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"--out {str(out)!r} is not writable (checked {str(probe)!r})")
    return path


def make_schema(env, expert: str = "perfect"):
    """The `DatasetSchema` of a collection from `env` (touch must be on) by the (effective)
    `expert` kind: the touch expert's datasets also hold the per-step `correction`."""
    from rgbs_jax.data.storage import DatasetSchema  # pylint: disable=import-outside-toplevel

    if env.tactile is None:
        raise ValueError("collection needs an env with touch (make_env(..., tactile=True))")
    s = env.image_size
    return DatasetSchema(
        task=env.config.task,
        camera_names=rc.CAMERA_NAMES,
        image_size=(s, s),
        num_contacts=env.tactile.num_points,
        tactile_node_names=rc.TACTILE_NODE_NAMES,
        init_state_dim=2 + env.mj_model.nq,
        extra_steps=("correction",) if expert == "touch" else (),
    )


def check_expert(path, expert: str, noise_share: float) -> None:
    """Refuses (ValueError) to add `expert`'s episodes to an existing dataset another expert (or
    noise share) collected; a dataset without "expert" metadata is the perfect-aim expert's."""
    from rgbs_jax.data.storage import DatasetReader  # pylint: disable=import-outside-toplevel

    if not (Path(path) / "zarr.json").exists():
        return
    meta = DatasetReader(path).metadata
    stored = meta.get("expert", "perfect")
    if stored != expert or (expert == "touch" and meta.get("aim_noise_share") != noise_share):
        raise ValueError(
            f"dataset {str(path)!r} was collected by the {stored!r} expert "
            f"(aim_noise_share {meta.get('aim_noise_share')}); this collection "
            f"runs {expert!r} (aim_noise_share {noise_share}): use another --out"
        )


def collect(
    env,
    out,
    episodes: int,
    *,
    seed: int = 0,
    num_steps: int | None = None,
    require_success: bool = True,
    max_tries: int | None = None,
    progress: bool = True,
    on_batch=None,
    expert: str = "touch",
    noise_share: float = 0.5,
) -> dict:
    """Collects until `episodes` episodes are stored in the dataset at `out` (resuming).

    Args:
      env: `rgbs_jax.sim.Env` with touch (rendering on for real data).
      out: dataset directory (created or appended to).
      episodes: episodes wanted in the store (committed ones count).
      seed: first episode seed; seeds are tried in increasing order, committed ones skipped.
      num_steps: rollout length (default: the env's episode length).
      require_success: keep successful episodes only (False keeps all: tests and debugging).
      max_tries: give up (RuntimeError) after this many new seeds (default 10 * episodes + W).
      on_batch: optional callback(batch records dict of numpy arrays, seeds) for tests.
      expert: "touch" (default) | "perfect" (`rgbs_jax.experts.registry`; a task without a touch
        expert runs "perfect"); noise_share: the touch expert's share of noisy aims.

    Returns:
      {"kept": episodes in the store, "tried": seeds tried in this call, "new": episodes added}.
    """
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    from rgbs_jax.data.storage import DatasetWriter  # pylint: disable=import-outside-toplevel
    from rgbs_jax.experts.kinds import effective_expert  # pylint: disable=import-outside-toplevel
    from rgbs_jax.experts.rollout import runner_for  # pylint: disable=import-outside-toplevel

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive int, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed!r}")
    path = check_out_dir(out)
    w = env.config.num_worlds
    steps = num_steps or env.episode_steps
    max_tries = max_tries or 10 * episodes + w
    kind = effective_expert(env.config.task, expert)
    check_expert(path, kind, float(noise_share))
    runner = runner_for(env, kind, **({"noise_share": float(noise_share)} if kind == "touch" else {}))
    cams = env.cameras
    metadata = {
        "source": "rgbs_jax.collect scripted expert",
        "hold_steps": HOLD_STEPS,
        "require_success": bool(require_success),
        "control_hz": 20.0,
    }
    if kind == "touch":  # a perfect-aim dataset keeps the metadata it always had
        metadata.update(expert=kind, aim_noise_share=float(noise_share))
    step_keys = (
        "rgb",
        "proprio",
        "action",
        "tactile",
        "contact_pos",
        "contact_force",
        "contact_mag",
        "contact_mask",
    ) + (("correction",) if kind == "touch" else ())
    tried = new = 0
    with DatasetWriter(path, make_schema(env, kind), metadata, mode="a") as writer:
        committed = set(writer.committed_seeds)
        bar = tqdm(
            total=episodes,
            initial=min(len(committed), episodes),
            unit="ep",
            desc=f"collect {env.config.task}",
            disable=not progress,
        )
        nxt = seed
        while writer.num_episodes < episodes:
            if tried >= max_tries:
                raise RuntimeError(
                    f"gave up after {tried} tried seeds: {writer.num_episodes} of "
                    f"{episodes} episodes kept (expert success too low?)"
                )
            batch = []
            while len(batch) < w:
                if nxt not in committed:
                    batch.append(nxt)
                nxt += 1
            state0, final, _, rec = runner.run(np.asarray(batch), steps, record=_collect_record)
            env.check_errors(final)
            rec = {k: np.asarray(v) for k, v in rec.items()}
            if on_batch is not None:
                on_batch(rec, batch)
            qpos0, init0 = np.asarray(state0.data.qpos), np.asarray(state0.init)
            for i, s in enumerate(batch):
                tried += 1
                n = episode_length(rec["finished"][:, i])
                if require_success and not rec["next_success"][n - 1, i]:
                    continue
                if writer.num_episodes >= episodes:
                    break
                steps_i = {k: rec[k][:n, i] for k in step_keys}
                if "correction" in steps_i:
                    steps_i["correction"] = steps_i["correction"].astype(np.uint8)
                meta = {
                    "K": np.asarray(cams.K),
                    "R": np.asarray(cams.R),
                    "t": np.asarray(cams.t),
                    "seed": int(s),
                    "task": env.config.task,
                    "init_state": np.concatenate([init0[i], qpos0[i]]).astype(np.float64),
                }
                writer.append_episode(steps_i, meta)
                committed.add(s)
                new += 1
                bar.update(1)
            bar.set_postfix(kept=writer.num_episodes, tried=tried)
        bar.close()
        kept = writer.num_episodes
    return {"kept": kept, "tried": tried, "new": new}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True, help=f"one of {sorted(TASKS)}")
    p.add_argument("--episodes", type=int, default=None, help="default: the paper's count")
    p.add_argument("--out", default=None, help="dataset dir (default data/<task>.zarr)")
    p.add_argument("--worlds", type=int, default=8)
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--steps", type=int, default=None, help="rollout length (default: the task's)")
    p.add_argument(
        "--expert",
        choices=("touch", "perfect"),
        default="touch",
        help="scripted expert (default touch: corrects from touch)",
    )
    p.add_argument(
        "--noise-share", type=float, default=0.5, help="touch expert: share of episodes with a noisy aim (default 0.5)"
    )
    p.add_argument(
        "--physics",
        choices=("warp", "mujoco"),
        default=None,
        help="who steps the physics (default: mujoco on a CPU, warp on a GPU)",
    )
    p.add_argument("--keep-all", action="store_true", help="keep failed episodes too (debugging/tests only)")
    a = p.parse_args(argv)
    if a.task not in TASKS:
        p.error(f"unknown --task {a.task!r}; known: {sorted(TASKS)}")
    episodes = default_episodes(a.task) if a.episodes is None else a.episodes
    if episodes < 1:
        p.error(f"--episodes must be >= 1, got {episodes}")
    if a.worlds < 1:
        p.error(f"--worlds must be >= 1, got {a.worlds}")
    if a.seed < 0:
        p.error(f"--seed must be >= 0, got {a.seed}")
    if not 0.0 <= a.noise_share <= 1.0:
        p.error(f"--noise-share must be in [0, 1], got {a.noise_share}")
    from rgbs_jax.experts.kinds import effective_expert, expert_suffix  # pylint: disable=import-outside-toplevel

    suffix = expert_suffix(effective_expert(a.task, a.expert), a.noise_share)
    out = a.out or f"data/{a.task}{suffix}.zarr"
    try:
        check_out_dir(out)
    except ValueError as e:
        p.error(str(e))
    from rgbs_jax.sim import make_env  # pylint: disable=import-outside-toplevel

    env = make_env(
        a.task,
        num_worlds=a.worlds,
        image_size=a.image_size,
        tactile=True,
        render=True,
        episode_steps=a.steps,
        physics=a.physics,
    )
    res = collect(
        env, out, episodes, seed=a.seed, require_success=not a.keep_all, expert=a.expert, noise_share=a.noise_share
    )
    print(f"{a.task}: {res['kept']} episodes in {out} ({res['new']} new, {res['tried']} seeds tried this run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
