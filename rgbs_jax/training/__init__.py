"""The training package behind `python -m rgbs_jax.train` (collect if needed, train, evaluate,
export one experiment; the CLI is `rgbs_jax.training.cli`, started by `rgbs_jax/train.py`).

One concept a module, in the order a step needs them:

    batch.py      batch_from_windows: sampled windows -> the policy's batch (saliency rendered
                  from the stored contacts, noise, erasing, augmentation)
    state.py      TrainState, the optimiser and schedule, EMA decay, initial states (one run, or
                  K stacked on a leading run axis)
    step.py       the pure update / step, the K-run step (make_seeds_step), the mesh, the
                  memoized build of policy, initial state and compiled step
    open_loop.py  open-loop diagnostics: action error vs the mean action, touch effect, live units
    vtclip.py     VT-CLIP stage 1 of the clip fusion and its graft into the policy
    data.py       ensure_dataset (collect when missing), load_data, the held-out episodes
    runs.py       the run set (K >= 1 runs of one config; one run is K = 1): run directories,
                  resume checks, the common resume step, restore
    loop.py       the loop and its hooks: metrics, open-loop error, periodic evaluation, checkpoints
    job.py        train / train_seeds: the whole job, then final evaluation, curves and export
    cli.py        argument parsing and main

The library part is pure and testable; `main` only parses arguments. One training step is ONE
jit-compiled function of (state, device dataset, normalizer) with the state donated: it samples
the batch on device (`rgbs_jax.data.sample_batch`), renders the saliency maps from the stored
dense contacts with the run's `SaliencyConfig` (`saliency_from_contacts`, the renderer of the env
and the runtime), augments RGB and saliency alike, draws the RGB overlay for the `rgb_overlay`
fusion, takes the loss gradient, applies the optax update and the EMA. No host data loader.

Devices. A `jax.sharding.Mesh` over `jax.devices()` with one axis "data": the batch is sharded
along it (batch_size must divide by the device count), parameters, optimiser state and the
dataset are replicated; XLA inserts the gradient all-reduce. The same code runs on 1 device. For
several hosts call `jax.distributed.initialize()` (coordinator address, process count and id from
the cluster's environment) before anything else touches JAX: `jax.devices()` then spans all hosts
and the mesh with it; each host must see the same dataset path. Only process 0 writes metrics
(checkpoints are written by all, as orbax requires).

Resume. The state (params, optimiser state, EMA, RNG key and step) is checkpointed every
`train.save_every` steps; rerunning the same command on an existing run directory (or `--resume`)
restores the last committed checkpoint and continues bit-for-bit (the per-step keys are split from
the restored RNG). `--fresh` moves an existing run directory aside instead. A checkpoint holds one
run's TrainState (no run axis), whether the run was trained alone or with other seeds.
"""

from rgbs_jax.training.batch import batch_from_windows
from rgbs_jax.training.cli import config_from_args, main, parse_args
from rgbs_jax.training.data import (
    DEVICE_KEYS,
    OPTIONAL_DEVICE_KEYS,
    device_dataset,
    ensure_dataset,
    heldout_dataset,
    load_data,
)
from rgbs_jax.training.job import export_run, train, train_runs, train_seeds
from rgbs_jax.training.loop import (
    CheckpointHook,
    Clock,
    EvalHook,
    LossWindow,
    MetricsHook,
    StepContext,
    periodic_eval,
    run_loop,
)
from rgbs_jax.training.open_loop import (
    OpenLoop,
    make_open_loop_error,
    mean_action,
    open_loop_postfix,
    open_loop_window_ids,
    reads_touch,
    remove_touch,
)
from rgbs_jax.training.runs import RunSet, check_same_run, common_start, read_run_json, seed_configs
from rgbs_jax.training.state import (
    TrainState,
    ema_decay,
    example_batch,
    init_train_state,
    lr_schedule,
    make_optimizer,
    seed_states,
    stack_states,
    unstack_state,
    variables_of,
)
from rgbs_jax.training.step import (
    build,
    compile_train_step,
    make_mesh,
    make_seeds_step,
    make_train_step,
    make_update,
    replicate,
)
from rgbs_jax.training.vtclip import (
    VTCLIP_DIR,
    VTCLIP_HELDOUT_PAIRS,
    graft_pretrained_vtclip,
    make_vtclip_retrieval,
    make_vtclip_step,
    pretrain_vtclip,
    vtclip_model,
    vtclip_optimizer,
    vtclip_pairs,
    vtclip_schedule,
)

__all__ = [
    "DEVICE_KEYS",
    "OPTIONAL_DEVICE_KEYS",
    "VTCLIP_DIR",
    "VTCLIP_HELDOUT_PAIRS",
    "CheckpointHook",
    "Clock",
    "EvalHook",
    "LossWindow",
    "MetricsHook",
    "OpenLoop",
    "RunSet",
    "StepContext",
    "TrainState",
    "batch_from_windows",
    "build",
    "check_same_run",
    "common_start",
    "compile_train_step",
    "config_from_args",
    "device_dataset",
    "ema_decay",
    "ensure_dataset",
    "example_batch",
    "export_run",
    "graft_pretrained_vtclip",
    "heldout_dataset",
    "init_train_state",
    "load_data",
    "lr_schedule",
    "main",
    "make_mesh",
    "make_open_loop_error",
    "make_optimizer",
    "make_seeds_step",
    "make_train_step",
    "make_update",
    "make_vtclip_retrieval",
    "make_vtclip_step",
    "mean_action",
    "open_loop_postfix",
    "open_loop_window_ids",
    "parse_args",
    "periodic_eval",
    "pretrain_vtclip",
    "read_run_json",
    "reads_touch",
    "remove_touch",
    "replicate",
    "run_loop",
    "seed_configs",
    "seed_states",
    "stack_states",
    "train",
    "train_runs",
    "train_seeds",
    "unstack_state",
    "variables_of",
    "vtclip_model",
    "vtclip_optimizer",
    "vtclip_pairs",
    "vtclip_schedule",
]
