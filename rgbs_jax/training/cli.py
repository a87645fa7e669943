"""`python -m rgbs_jax.train`: collect (if needed), train, evaluate and export one experiment.

python -m rgbs_jax.train                                   # the default job (module docstring
                                                           # of rgbs_jax.config; CPU preset
                                                           # on a machine without a GPU)
python -m rgbs_jax.train --config train/pick_place_dp.toml --set policy.fusion=concat
python -m rgbs_jax.train --preset cpu --set train.steps=200 --eval-episodes 2
python -m rgbs_jax.train --config train/pick_place_dp.toml --seeds 0 1 2   # 3 seeds, one program
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import jax

from rgbs_jax import provenance
from rgbs_jax.config import PRESETS, TrainConfig, load_config
from rgbs_jax.training.job import train, train_seeds
from rgbs_jax.training.runs import seed_configs


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m rgbs_jax.train",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", help="experiment file (.toml / .json), e.g. train/pick_place_dp.toml")
    p.add_argument(
        "--preset",
        choices=PRESETS,
        help="base layer (default: the file's, else 'paper' on a GPU and 'cpu' without one)",
    )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a field, e.g. --set policy.head=act --set train.steps=1000",
    )
    p.add_argument("--name", help="run name (= --set name=...)")
    p.add_argument("--runs-dir", help="where runs go (default runs/)")
    p.add_argument("--steps", type=int, help="= --set train.steps=N")
    p.add_argument(
        "--eval-episodes", type=int, help="evaluate on the first N evaluation states (= --set eval.episodes=N)"
    )
    p.add_argument(
        "--wandb",
        metavar="PROJECT",
        help="also log to this Weights & Biases project (= --set train.wandb=PROJECT; the "
        "'wandb' extra; WANDB_MODE=offline logs without a network)",
    )
    p.add_argument(
        "--resume", action="store_true", help="continue the run (the default when its directory has checkpoints)"
    )
    p.add_argument("--fresh", action="store_true", help="move an existing run directory aside first")
    p.add_argument("--no-eval", action="store_true", help="skip the final evaluation")
    p.add_argument("--no-export", action="store_true", help="skip writing policy.rgbs")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        metavar="S",
        help="train these seeds of the config together in one program (one vmapped step), each in "
        "its own run directory <name>_seed<S>, evaluated together at the end",
    )
    return p.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    sets = list(args.sets)
    for flag, key in (
        (args.name, "name"),
        (args.runs_dir, "runs_dir"),
        (args.steps, "train.steps"),
        (args.eval_episodes, "eval.episodes"),
        (args.wandb, "train.wandb"),
    ):
        if flag is not None:
            sets.append(f"{key}={json.dumps(flag)}")
    default = "paper"
    if args.preset is None and jax.default_backend() == "cpu":
        default = "cpu"
    cfg = load_config(args.preset, args.config, sets, default_preset=default)
    if args.preset is None and default == "cpu" and cfg.preset == "cpu":
        print("no GPU found: using the CPU preset (tiny images and model; --preset paper to override)")
    return cfg


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        cfg = config_from_args(args)
    except (ValueError, TypeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.print_config:
        print(cfg.to_json())
        return 0
    kw = dict(
        resume=True,
        fresh=args.fresh,
        progress=not args.no_progress,
        run_eval=not args.no_eval,
        export=not args.no_export,
    )
    if args.seeds:
        try:
            seed_configs(cfg, args.seeds)
        except ValueError as e:
            print(f"error: --seeds: {e}", file=sys.stderr)
            return 2
    with provenance.cli_command("rgbs_jax.train", argv):  # recorded in <run>/provenance.json
        outs = train_seeds(cfg, args.seeds, **kw) if args.seeds else [train(cfg, **kw)]
    for out in outs:
        if math.isfinite(out["loss"]):
            print(
                f"done: {out['run_dir']} at step {out['step']} (loss {out['loss']:.4f}, "
                f"{out['steps_per_s']:.2f} steps/s)"
            )
        else:  # nothing left to train: the run was complete already
            print(f"done: {out['run_dir']} was complete at step {out['step']}")
    return 0
