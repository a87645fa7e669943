"""The training job: a run set (`RunSet.open`), its data, the memoized policy / state / compiled
step (`build`), VT-CLIP stage 1 for ``clip``, resume, the loop with its hooks, then the final
evaluation, the learning curves and the export. `train` is one run (K = 1), `train_seeds` K seeds
of one config; both are `train_runs`."""

from __future__ import annotations

import os

import jax
import numpy as np
from tqdm import tqdm

from rgbs_jax.config import TrainConfig
from rgbs_jax.metrics import MetricsLogger, log_eval_media, open_wandb, plot_curves
from rgbs_jax.pretrain import ensure_rgb_init
from rgbs_jax.training.data import ensure_dataset, heldout_dataset, load_data
from rgbs_jax.training.loop import CheckpointHook, Clock, EvalHook, LossWindow, MetricsHook, Progress, run_loop
from rgbs_jax.training.open_loop import OpenLoop
from rgbs_jax.training.runs import RunSet, seed_configs
from rgbs_jax.training.step import build, make_mesh, replicate
from rgbs_jax.training.vtclip import graft_pretrained_vtclip, pretrain_vtclip


def train(
    cfg: TrainConfig,
    *,
    resume: bool = True,
    fresh: bool = False,
    stop_after: int | None = None,
    progress: bool = True,
    run_eval: bool = True,
    export: bool = True,
    eval_overrides: dict | None = None,
    devices=None,
) -> dict:
    """Runs the experiment: dataset, training with checkpoints, evaluation, export.

    Args:
      cfg: the resolved TrainConfig.
      resume: continue from the last checkpoint of an existing run directory (else refuse one
        holding checkpoints).
      fresh: move an existing run directory aside (to `<run>.old-<time>`) and start over.
      stop_after: stop after this many total steps (tests; the schedule still spans train.steps).
      run_eval: evaluate normal / occluded after training (`rgbs_jax.evaluate`).
      export: write `<run>/policy.rgbs` through `rgbs_jax.export` when that module exists.
      eval_overrides: the periodic and final evaluations' options by name (`evaluate.split_options`:
        the EvalRequest's and InferenceSettings' fields, env, worlds, devices, saliency).
      devices: devices of the mesh (default: all).

    Returns:
      {"run_dir", "step", "loss", "steps_per_s", "eval" (results or None)}.
    """
    return train_runs(
        [cfg],
        resume=resume,
        fresh=fresh,
        stop_after=stop_after,
        progress=progress,
        run_eval=run_eval,
        export=export,
        eval_overrides=eval_overrides,
        devices=devices,
    )[0]


def train_seeds(
    cfg: TrainConfig,
    seeds,
    *,
    resume: bool = True,
    fresh: bool = False,
    stop_after: int | None = None,
    progress: bool = True,
    run_eval: bool = True,
    export: bool = True,
    eval_overrides: dict | None = None,
    devices=None,
) -> list[dict]:
    """`train` for K seeds of one config in one program: the K TrainStates (parameters, Adam
    state, EMA, sampling key) carry a leading seed axis and one compiled step takes a step of
    every seed (`make_seeds_step`, a `jax.vmap` of the training step), each on its own batches
    of the shared device dataset. Every seed is an ordinary run directory
    (`seed_configs`: `<runs_dir>/<name>_seed<s>`, its own config.json, metrics, checkpoints,
    evaluation and policy.rgbs), loadable, evaluable and exportable on its own; seed s starts from
    exactly the state of `train` with train.seed = s. The open-loop error uses the first seed's
    windows for all. Periodic and final evaluations evaluate the K policies in one batched
    rollout (`evaluate.Evaluator`).

    Resume: the seeds restart together from the last step that all of them have committed (a
    kill between the K checkpoint writes leaves some seeds one save ahead; their existing
    checkpoints are kept, not written again). Returns one `train` result per seed.
    """
    return train_runs(
        seed_configs(cfg, seeds),
        resume=resume,
        fresh=fresh,
        stop_after=stop_after,
        progress=progress,
        run_eval=run_eval,
        export=export,
        eval_overrides=eval_overrides,
        devices=devices,
    )


def train_runs(
    cfgs: list[TrainConfig],
    *,
    resume: bool,
    fresh: bool,
    stop_after: int | None,
    progress: bool,
    run_eval: bool,
    export: bool,
    eval_overrides: dict | None,
    devices,
) -> list[dict]:
    """The training job of the run set `cfgs` (K >= 1 configs differing only in train.seed and
    the name; see `RunSet`): one `train` result per run."""
    runs = RunSet.open(cfgs, resume=resume, fresh=fresh)
    cfg = runs.cfg  # everything but the name and the seed is the same for all
    mesh = make_mesh(devices)
    n_dev = mesh.devices.size
    if cfg.train.batch_size % n_dev:
        raise ValueError(
            f"config field train.batch_size={cfg.train.batch_size} must be divisible by the number of devices ({n_dev})"
        )
    normalizer = runs.stored_normalizer()  # the checkpoint's copy when resuming
    ensure_rgb_init(cfg)  # a missing default trunk of rgb_init is made first
    path = ensure_dataset(cfg)
    ds, normalizer, dd = load_data(cfg, path, normalizer)
    runs.write_normalizer(normalizer)
    dd, normalizer = replicate(dd, mesh), replicate(normalizer, mesh)
    heldout = heldout_dataset(cfg, ds)
    open_loop = OpenLoop(cfg, dd, heldout, normalizer, mesh) if cfg.train.open_loop_every else None

    _, init_host, step_fn = build(cfg, dd, normalizer, mesh, runs.seeds)
    state = replicate(init_host, mesh)
    if runs.start_step is None and cfg.policy.fusion == "clip" and cfg.train.clip_pretrain_steps:
        # stage 1 (App. D); a resumed run's checkpoint already holds the frozen encoders
        clip_vars = pretrain_vtclip(runs.cfgs, dd, heldout, normalizer, progress=progress)
        state = replicate(graft_pretrained_vtclip(state, runs.from_run_axis(clip_vars)), mesh)
    state = runs.restore(state, mesh)
    start = runs.start_step or 0

    # the W&B runs (train.wandb; None when off) outlive the loop's loggers: the final evaluation's
    # success and media go to them too, and they are finished last, also when training fails
    trackers = (
        [open_wandb(c.train.wandb, d, name=c.name, config=c.to_dict()) for c, d in zip(runs.cfgs, runs.run_dirs)]
        if jax.process_index() == 0
        else [None] * runs.size
    )
    failed = True
    try:
        outs = _train_loop(
            cfg,
            runs,
            dd,
            normalizer,
            heldout,
            open_loop,
            step_fn,
            state,
            start,
            trackers,
            stop_after=stop_after,
            progress=progress,
            run_eval=run_eval,
            export=export,
            eval_overrides=eval_overrides,
            n_dev=n_dev,
        )
        failed = False
        return outs
    finally:
        for t in trackers:
            if t is not None:
                t.finish(exit_code=1 if failed else 0)


def _train_loop(
    cfg,
    runs,
    dd,
    normalizer,
    heldout,
    open_loop,
    step_fn,
    state,
    start,
    trackers,
    *,
    stop_after,
    progress,
    run_eval,
    export,
    eval_overrides,
    n_dev,
) -> list[dict]:
    """`train_runs` from its loop on: train, evaluate, plot, export (W&B runs `trackers` open)."""
    loggers = (
        [MetricsLogger(d, resume_step=start, wandb_run=t) for d, t in zip(runs.run_dirs, trackers)]
        if jax.process_index() == 0
        else [None] * runs.size
    )
    end = cfg.train.steps if stop_after is None else min(stop_after, cfg.train.steps)
    print(
        f"training {runs.describe()}{cfg.name}: {cfg.policy.head} + {cfg.policy.fusion}, {end - start} steps "
        f"of batch {cfg.train.batch_size} on {n_dev} {jax.default_backend()} device(s); run dir "
        f"{', '.join(runs.run_dirs)}"
    )
    bar = tqdm(total=end, initial=start, disable=not progress, dynamic_ncols=True, desc="train")
    clock, losses, shown = Clock(), LossWindow(runs.size), Progress(bar)
    evaluation = EvalHook(cfg, runs, normalizer, loggers, eval_overrides, clock, shown, run_eval)
    hooks = [
        MetricsHook(cfg, runs, loggers, losses, clock, shown, end, open_loop),
        evaluation,
        CheckpointHook(cfg, runs, normalizer, loggers, losses, end),
    ]
    state = run_loop(step_fn, state, dd, normalizer, start, end, hooks, clock, losses, bar)
    bar.close()
    for lg in loggers:
        if lg is not None:
            lg.close()
    sps = clock.steps_per_s()
    step = int(np.asarray(jax.device_get(state.step)).reshape(-1)[0])
    outs = [
        {"run_dir": d, "step": step, "loss": float(losses.last[r]), "steps_per_s": sps, "eval": None}
        for r, d in enumerate(runs.run_dirs)
    ]
    if step < cfg.train.steps:
        print(f"stopped at step {step} of {cfg.train.steps} (resume to continue)")
        return outs
    if run_eval:
        from rgbs_jax import evaluate as evaluate_lib  # the simulator stack (data.SIM_IMPORT)

        # the periodic evaluations' evaluator (env and compiled rollout) serves the final one (same settings)
        evals = evaluate_lib.evaluate_runs(runs.run_dirs, evaluator=evaluation.evaluator, **(eval_overrides or {}))
        for out, ev, tracker in zip(outs, evals, trackers):
            out["eval"] = ev
            if jax.process_index() == 0 and ev.get("step") == step != evaluation.logged_at:
                with MetricsLogger(out["run_dir"], wandb_run=tracker) as final_log:
                    final_log.log(step, {f"eval/success_{c}": v for c, v in ev["success"].items()})
            if ev.get("out_dir"):
                log_eval_media(tracker, ev["out_dir"], step)
    if jax.process_index() == 0:
        for d in runs.run_dirs:
            curves = plot_curves(d)
            if curves and progress:
                print(f"learning curves in {curves}")
    if export:
        for d in runs.run_dirs:
            export_run(d)
    return outs


def export_run(run_dir: str) -> str | None:
    """`<run>/policy.rgbs` via `rgbs_jax.export.export_checkpoint` (the latest checkpoint) if that
    module exists."""
    try:
        from rgbs_jax import export as export_lib  # optional: the deployable artifact's writer
    except ImportError:
        print("rgbs_jax.export is not available: skipping the export of policy.rgbs")
        return None
    out = os.path.join(run_dir, "policy.rgbs")
    export_lib.export_checkpoint(run_dir, out)
    print(f"exported {out}")
    return out
