"""The training loop of a run set and its hooks.

`run_loop` takes the compiled step of the stacked state from `start` to `end`; after every step
each hook whose time has come runs, in order: `MetricsHook` (a metrics.csv / TensorBoard row per
run, with the open-loop `val/*` metrics when they are due), `EvalHook` (periodic closed-loop
success) and `CheckpointHook` (each run's checkpoint, retention). The hooks share a `StepContext`
(the step, the state, the step's metrics, the evaluation's success for the checkpoint), the
`Clock` (training time, the hooks' time paused out) and the `LossWindow` (the losses since the
last row)."""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable
from typing import Protocol

import jax
import numpy as np

from rgbs_jax import checkpoint as ckpt
from rgbs_jax.config import TrainConfig
from rgbs_jax.training.open_loop import OpenLoop, open_loop_postfix
from rgbs_jax.training.runs import RunSet
from rgbs_jax.training.state import TrainState


class Clock:
    """Training time and steps since the end of the first step (so compilation is excluded);
    the time of the hooks that measure (open-loop error, evaluation) is paused out."""

    def __init__(self):
        self.t0: float | None = None
        self.steps = 0

    def tick(self, loss) -> None:
        """After a step: the first one starts the clock once its `loss` is computed."""
        if self.t0 is None:
            jax.block_until_ready(loss)
            self.t0, self.steps = time.perf_counter(), 0
        else:
            self.steps += 1

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    @contextlib.contextmanager
    def paused(self):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.t0 += time.perf_counter() - t

    def steps_per_s(self) -> float:
        """Training steps per second so far (NaN before the second step)."""
        if self.t0 is None or not self.steps:
            return float("nan")
        return self.steps / (time.perf_counter() - self.t0)


class LossWindow:
    """Each run's training losses since the last metrics row (device scalars, read when needed)."""

    def __init__(self, n_runs: int):
        self.n_runs = n_runs
        self.pending: list = []
        self.last = np.full((n_runs,), np.nan)  # (K,) mean of the last row

    def add(self, loss) -> None:
        self.pending.append(loss)

    def mean(self) -> np.ndarray:
        """(K,) mean loss per run over the pending steps."""
        return np.mean(np.reshape(jax.device_get(self.pending), (len(self.pending), self.n_runs)), axis=0)

    def take(self) -> np.ndarray:
        """The pending steps' mean, which becomes `last`; the window starts empty again."""
        self.last, self.pending = self.mean(), []
        return self.last

    def current(self) -> np.ndarray:
        """The pending steps' mean, or the last row's when none are pending (checkpoint loss)."""
        return self.mean() if self.pending else self.last


class Progress:
    """The tqdm bar and its postfix fields (kept across updates)."""

    def __init__(self, bar):
        self.bar, self.postfix = bar, {}

    def show(self, **fields) -> None:
        self.postfix.update(fields)
        self.bar.set_postfix(self.postfix)


@dataclasses.dataclass
class StepContext:
    """What the hooks of one step see: the total step count `k` done, the stacked state and the
    step's metrics (device values; both in the run set's layout, `RunSet`); `success` is set by `EvalHook` (each run's
    mean success) for `CheckpointHook`."""

    k: int
    state: TrainState
    metrics: dict
    success: list | None = None


class Hook(Protocol):
    def due(self, ctx: StepContext) -> bool: ...

    def __call__(self, ctx: StepContext) -> None: ...


def run_loop(
    step_fn: Callable,
    state: TrainState,
    dd,
    normalizer,
    start: int,
    end: int,
    hooks: list,
    clock: Clock,
    losses: LossWindow,
    bar,
) -> TrainState:
    """Steps `start` .. `end` - 1 of the compiled `step_fn`, the due `hooks` after each; returns
    the last state."""
    for i in range(start, end):
        state, m = step_fn(state, dd, normalizer)
        losses.add(m["train/loss"])
        clock.tick(m["train/loss"])
        bar.update(1)
        ctx = StepContext(k=i + 1, state=state, metrics=m)
        for hook in hooks:
            if hook.due(ctx):
                hook(ctx)
    return state


class MetricsHook:
    """Every train.log_every steps, at the last step and with every open-loop measurement: one
    row per run (metrics.csv, TensorBoard) of the step's train/* metrics, train/loss_mean over
    the steps since the last row, train/steps_per_s and, every train.open_loop_every steps, the
    open-loop `val/*` metrics of each run's EMA weights (`OpenLoop`; not counted as training
    time)."""

    def __init__(
        self,
        cfg: TrainConfig,
        runs: RunSet,
        loggers: list,
        losses: LossWindow,
        clock: Clock,
        progress: Progress,
        end: int,
        open_loop: OpenLoop | None,
    ):
        self.cfg, self.runs, self.loggers, self.losses, self.clock = cfg, runs, loggers, losses, clock
        self.progress, self.end, self.open_loop = progress, end, open_loop

    def open_loop_due(self, k: int) -> bool:
        return self.open_loop is not None and k % self.cfg.train.open_loop_every == 0

    def due(self, ctx: StepContext) -> bool:
        return ctx.k % self.cfg.train.log_every == 0 or ctx.k == self.end or self.open_loop_due(ctx.k)

    def __call__(self, ctx: StepContext) -> None:
        host = jax.device_get(ctx.metrics)
        last_loss = self.losses.take()
        elapsed = self.clock.elapsed()
        ols, fields = [None] * self.runs.size, {}
        if self.open_loop_due(ctx.k):
            with self.clock.paused():  # steps/s counts training only
                ols = [self.open_loop(v) for v in self.runs.ema_variables(ctx.state)]
            fields = open_loop_postfix(ols[0])
        for r, logger in enumerate(self.loggers):
            vals = {n: float(np.asarray(v).reshape(-1)[r]) for n, v in host.items()}
            vals["train/loss_mean"] = float(last_loss[r])
            if self.clock.steps:
                vals["train/steps_per_s"] = self.clock.steps / max(elapsed, 1e-9)
            if ols[r] is not None:
                vals.update(ols[r])
            if logger is not None:
                logger.log(ctx.k, vals)
        self.progress.show(**fields, loss="/".join(f"{x:.4f}" for x in last_loss))


def periodic_eval(
    evaluator, request, cfgs: list[TrainConfig], ema_vars: list, normalizer, step: int, loggers
) -> list[float]:
    """Closed-loop success (mean over conditions) of each run's EMA weights during training, all
    runs in one rollout (`evaluate.Evaluator.run` of `request`, an `EvalRequest`): the evaluator
    keeps the env and its compiled rollout from one call to the next. Logged as
    eval/success_<condition>."""
    loadeds = [
        ckpt.LoadedPolicy(
            config=c, policy_config=c.policy_config, variables=v, normalizer=normalizer, step=step, path=c.run_dir
        )
        for c, v in zip(cfgs, ema_vars)
    ]
    results = evaluator.run(loadeds, request, progress=False)
    for res, logger in zip(results, loggers):
        if logger is not None:
            logger.log(step, {f"eval/success_{c}": v for c, v in res.success.items()})
    return [float(np.mean(list(res.success.values()))) for res in results]


class EvalHook:
    """Every train.eval_every steps: `periodic_eval` of every run (not counted as training time);
    its success goes into that step's checkpoints (`StepContext.success`). The last step is left to
    the final evaluation when there is one, unless train.best_by is "success" (its checkpoint
    needs the number). `evaluator` (the env and compiled rollout, made at the first periodic
    evaluation from `eval_overrides`, `evaluate.split_options`) and `logged_at` (the last step
    whose success is in metrics.csv) serve the final evaluation."""

    def __init__(
        self,
        cfg: TrainConfig,
        runs: RunSet,
        normalizer,
        loggers: list,
        eval_overrides,
        clock: Clock,
        progress: Progress,
        run_eval: bool,
    ):
        self.cfg, self.runs, self.normalizer, self.loggers = cfg, runs, normalizer, loggers
        self.eval_overrides, self.clock, self.progress, self.run_eval = eval_overrides, clock, progress, run_eval
        self.evaluator = None  # an `evaluate.Evaluator`, made at the first periodic evaluation
        self.request = None
        self.logged_at: int | None = None

    def due(self, ctx: StepContext) -> bool:
        t = self.cfg.train
        if not (t.eval_every > 0 and ctx.k % t.eval_every == 0):
            return False
        # at the last step the final evaluation below measures this step (and logs it)
        return not (ctx.k == t.steps and self.run_eval and t.best_by != "success")

    def make_evaluator(self):
        """The runs' evaluator with the final evaluation's settings (`eval_overrides`), once."""
        if self.evaluator is None:
            from rgbs_jax import evaluate as evaluate_lib  # the simulator stack (data.SIM_IMPORT)

            env_kw, inference, self.request = evaluate_lib.split_options(self.eval_overrides or {})
            self.evaluator = evaluate_lib.Evaluator(
                self.runs.cfgs[0], self.normalizer, policies=self.runs.size, inference=inference, **env_kw
            )
        return self.evaluator

    def __call__(self, ctx: StepContext) -> None:
        with self.clock.paused():
            ctx.success = periodic_eval(
                self.make_evaluator(),
                self.request,
                self.runs.cfgs,
                self.runs.ema_variables(ctx.state),
                self.normalizer,
                ctx.k,
                self.loggers,
            )
        self.logged_at = ctx.k
        self.progress.show(success="/".join(f"{x:.2f}" for x in ctx.success))


class CheckpointHook:
    """Every train.save_every steps, at the last step and after every periodic evaluation: each
    run's checkpoint (state, EMA variables, config, normalizer; the loss since the last row and
    the success for train.best_by), then retention (train.keep). A step a run committed before
    this job (a kill between the K writes) is kept, not written again."""

    def __init__(self, cfg: TrainConfig, runs: RunSet, normalizer, loggers: list, losses: LossWindow, end: int):
        self.cfg, self.runs, self.loggers, self.losses, self.end = cfg, runs, loggers, losses, end
        self.managers = runs.managers  # made here (before the first step) if `restore` did not
        self.committed = [set(ckpt.committed_steps(d)) for d in runs.run_dirs]
        self.cfg_dicts, self.norm_dict = [c.to_dict() for c in runs.cfgs], normalizer.to_dict()

    def due(self, ctx: StepContext) -> bool:
        return ctx.k % self.cfg.train.save_every == 0 or ctx.k == self.end or ctx.success is not None

    def __call__(self, ctx: StepContext) -> None:
        loss_for_best = self.losses.current()
        ema_vars = self.runs.ema_variables(ctx.state)
        success = ctx.success if ctx.success is not None else [None] * self.runs.size
        run_states = self.runs.split(ctx.state)
        for r, mgr in enumerate(self.managers):
            if ctx.k in self.committed[r]:  # written before a kill that stopped the other seeds' writes
                continue
            ckpt.save(
                mgr,
                ctx.k,
                run_states[r],
                ema_vars[r],
                self.cfg_dicts[r],
                self.norm_dict,
                loss=float(loss_for_best[r]),
                success=success[r],
            )
            ckpt.prune(mgr, self.cfg.train.keep, self.cfg.train.best_by)
            if self.loggers[r] is not None:
                self.loggers[r].flush()
