"""`python -m rgbs_jax.tables`: the paper's simulation tables, run and written with intervals.

    python -m rgbs_jax.tables table1                      # DP x pick_place x 6 fusions x seeds 0 1 2
    python -m rgbs_jax.tables table1 --tasks all --heads all
    python -m rgbs_jax.tables table3 table4 table5         # the ablations (pick_place, DP)
    python -m rgbs_jax.tables table1 --report-only         # rewrite results/ from the runs on disk

Every cell is one configuration (task, head, fusion or variant) trained for K seeds in one program
(`train.train_seeds`, run directories `<runs>/<name>_seed<s>`) with the chosen preset (`--preset`,
default "gpu": the GPU protocol; "cpu" without a GPU), then evaluated on the task's evaluation
states, normal and occluded, with the K policies in one batched rollout; Table 1 also under
"occluded_no_touch" (occluded, touch removed from the policy's input: `TABLE_CONDITIONS`),
evaluated after training into `<run>/eval_occluded_no_touch/`. Cells shared by several
tables (DP x pick_place x RGB-S is Table 1's, Table 3's "force RGB-S", Table 4's 0 px and Table
5's "early") are trained once. A cell whose runs already hold their final evaluation is not run
again; a cut job resumes where it stopped (`train_seeds` resumes its checkpoints).

The variants. Table 3: vision-only, RGB overlay (fusion `rgb_overlay`), binary RGB-S (trained and
evaluated with `saliency.mode=binary`, re-rendered from the stored contacts: no re-collection) and
force RGB-S. Table 4: the RGB-S policies evaluated with each episode's saliency shifted by 0, 25,
50, 100 px of the paper's 224 px images, scaled to the run's image size, in a random direction
fixed within the episode (`evaluate --random-shift`). Table 5: late, intermediate and early fusion
(fusions `rgbs_late`, `rgbs_mid`, `rgbs`).

Outputs in `--out` (default `results/`; a preset other than "gpu" writes to `results/<preset>/`,
so a CPU smoke run never overwrites the GPU tables; finished runs are looked for in the runs
directory, then in `results/runs/`, where `--import` puts runs made elsewhere): `<table>.md` (a summary grid with the paper's number
beside ours, then per cell and condition: mean over seeds, the 95 % t interval over seeds, the 95 %
two-level bootstrap interval, each seed's rate with its 95 % Wilson interval; then the paired
tests: McNemar's exact test per cell of occluded against occluded_no_touch, and per condition of
RGB-S against every other cell of its task and head, the episodes paired by seed and state), `<table>.png`
(grouped bars, normal and occluded side by side, whiskers = the t interval, or the bootstrap one
for a single seed, the paper's value as a black tick), and `<table>/<run>.json` (per-episode
results, the config, the commit, the GPU model and the command of that run). A cell with no
finished run says "not run"; a cell is never filled from anything but its own runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

from envs.robot.constants import IMAGE_SIZE as PAPER_IMAGE_SIZE  # the paper's 224 px
from rgbs_jax import provenance, stats
from rgbs_jax.config import CONDITION_COLORS, CONDITION_LABELS, CONDITIONS, DEFAULT_CONDITIONS

TABLES = ("table1", "table3", "table4", "table5")
TABLE1_FUSIONS = ("vision", "concat", "film", "clip", "cross_attn", "rgbs")
TABLE4_SHIFTS = (0, 25, 50, 100)  # px of the paper's 224 px images
# Each table's default conditions (`--conditions` replaces them for every table). Table 1 adds
# "occluded_no_touch" to the paper's two, on every preset: it is the control that says whether a
# fusion's occluded success comes from touch (the reproduction criterion "removing touch costs
# RGB-S at least 10 points"), evaluated once after training into <run>/eval_occluded_no_touch/
# (one rollout of the occluded states per cell, all seeds batched: about half the final
# evaluation's cost) and paired per state with "occluded". The ablations keep the paper's two:
# their question is the variant, and each column would cost every one of their cells a rollout.
TABLE_CONDITIONS = {
    "table1": (*DEFAULT_CONDITIONS, "occluded_no_touch"),
    "table3": DEFAULT_CONDITIONS,
    "table4": DEFAULT_CONDITIONS,
    "table5": DEFAULT_CONDITIONS,
}
# Pairs of conditions compared per cell by McNemar's exact test when the table has both.
PAIRED_CONDITIONS = (("occluded", "occluded_no_touch"), ("occluded", "occluded_after_touch"))
PROVENANCE = provenance.FILE  # in each run directory: commit, device, command of each job (rgbs_jax.provenance)
TITLES = {
    "table1": "Table 1: simulation success rates (%)",
    "table3": "Table 3: ablation on tactile saliency rendering (pick_place, DP)",
    "table4": "Table 4: ablation on spatial misalignment (pick_place, DP, RGB-S)",
    "table5": "Table 5: architecture ablation (pick_place, DP)",
}

# The paper's numbers (normal, occluded) in %: Table 1 by (head, fusion, task), the ablations by row.
PAPER_TABLE1 = {
    ("bc_mlp", "vision"): {"pick_place": (7.4, 0.0), "cube_push": (33.3, 0.0), "rotate_cross": (10.0, 2.0)},
    ("bc_mlp", "concat"): {"pick_place": (13.2, 0.0), "cube_push": (41.7, 0.0), "rotate_cross": (28.0, 6.0)},
    ("bc_mlp", "film"): {"pick_place": (6.6, 0.0), "cube_push": (50.0, 3.3), "rotate_cross": (8.0, 0.0)},
    ("bc_mlp", "clip"): {"pick_place": (3.3, 0.0), "cube_push": (38.3, 3.3), "rotate_cross": (28.0, 2.0)},
    ("bc_mlp", "cross_attn"): {"pick_place": (3.3, 8.3), "cube_push": (45.0, 21.7), "rotate_cross": (18.0, 6.0)},
    ("bc_mlp", "rgbs"): {"pick_place": (18.2, 6.6), "cube_push": (48.3, 21.7), "rotate_cross": (40.0, 24.0)},
    ("act", "vision"): {"pick_place": (58.7, 0.0), "cube_push": (75.0, 1.7), "rotate_cross": (66.0, 16.0)},
    ("act", "concat"): {"pick_place": (67.8, 5.8), "cube_push": (80.0, 0.0), "rotate_cross": (92.0, 20.0)},
    ("act", "film"): {"pick_place": (36.4, 0.8), "cube_push": (71.7, 13.3), "rotate_cross": (60.0, 18.0)},
    ("act", "clip"): {"pick_place": (38.0, 19.0), "cube_push": (60.0, 48.3), "rotate_cross": (68.0, 40.0)},
    ("act", "cross_attn"): {"pick_place": (67.8, 6.6), "cube_push": (68.3, 23.3), "rotate_cross": (84.0, 26.0)},
    ("act", "rgbs"): {"pick_place": (63.6, 13.2), "cube_push": (81.7, 45.0), "rotate_cross": (88.0, 26.0)},
    ("dp", "vision"): {"pick_place": (71.9, 7.4), "cube_push": (96.7, 25.0), "rotate_cross": (78.0, 26.0)},
    ("dp", "concat"): {"pick_place": (72.7, 14.9), "cube_push": (90.0, 25.0), "rotate_cross": (80.0, 38.0)},
    ("dp", "film"): {"pick_place": (71.9, 13.2), "cube_push": (95.0, 38.3), "rotate_cross": (64.0, 42.0)},
    ("dp", "clip"): {"pick_place": (62.0, 24.8), "cube_push": (85.0, 43.3), "rotate_cross": (64.0, 48.0)},
    ("dp", "cross_attn"): {"pick_place": (42.1, 34.7), "cube_push": (71.7, 46.7), "rotate_cross": (70.0, 52.0)},
    ("dp", "rgbs"): {"pick_place": (78.5, 39.7), "cube_push": (93.3, 43.3), "rotate_cross": (88.0, 50.0)},
}
PAPER_TABLE3 = {"vision": (71.9, 7.4), "rgb_overlay": (65.3, 33.1), "binary": (65.3, 27.3), "force": (78.5, 39.7)}
PAPER_TABLE4 = {0: (78.5, 39.7), 25: (66.9, 32.2), 50: (70.2, 24.0), 100: (62.0, 9.9)}
PAPER_TABLE5 = {"late": (73.6, 35.5), "mid": (73.6, 22.3), "early": (78.5, 39.7)}
HEAD_LABELS = {"dp": "DP", "act": "ACT", "bc_mlp": "BC-MLP"}


@dataclasses.dataclass(frozen=True)
class Cell:
    """One row of a table: a training configuration and how it is evaluated.

    Attributes:
      table: "table1" | "table3" | "table4" | "table5".
      label: the row's name in the table ("Ours (RGB-S)", "Binary RGB-S", "25 px", ...).
      task, head, fusion: the configuration.
      variant: "" or "binary" (Table 3: saliency.mode=binary in training and evaluation).
      shift_224: Table 4's saliency shift in px of 224 px images (0: none).
      paper: the paper's (normal, occluded) in %, or None.
    """

    table: str
    label: str
    task: str
    head: str
    fusion: str
    variant: str = ""
    shift_224: int = 0
    paper: tuple | None = None

    def train_sets(self) -> list[str]:
        sets = [f"task={self.task}", f"policy.head={self.head}", f"policy.fusion={self.fusion}"]
        if self.variant == "binary":
            sets.append("saliency.mode=binary")
        return sets

    def shift_px(self, image_size: int) -> int:
        """The shift in pixels of the run's images."""
        return int(round(self.shift_224 * image_size / PAPER_IMAGE_SIZE))

    def eval_dir(self, image_size: int, conditions: Sequence[str] | None = None) -> str:
        """Where its runs' evaluation is (`conditions`: the extra ones, evaluated apart)."""
        from rgbs_jax.evaluate import eval_dir_name

        return eval_dir_name(random_shift=self.shift_px(image_size), conditions=conditions)


def table_cells(
    table: str,
    tasks: Sequence[str] = ("pick_place",),
    heads: Sequence[str] = ("dp",),
    fusions: Sequence[str] = TABLE1_FUSIONS,
) -> list[Cell]:
    """The rows of `table`; Table 1 over tasks x heads x fusions, the ablations on pick_place with
    DP (as in the paper)."""
    from rgbs_jax.evaluate import FUSION_LABELS

    if table == "table1":
        return [
            Cell("table1", FUSION_LABELS[f], t, h, f, paper=PAPER_TABLE1.get((h, f), {}).get(t))
            for t in tasks
            for h in heads
            for f in fusions
        ]
    if table == "table3":
        return [
            Cell("table3", "Vision-only", "pick_place", "dp", "vision", paper=PAPER_TABLE3["vision"]),
            Cell("table3", "RGB Overlay", "pick_place", "dp", "rgb_overlay", paper=PAPER_TABLE3["rgb_overlay"]),
            Cell("table3", "Binary RGB-S", "pick_place", "dp", "rgbs", variant="binary", paper=PAPER_TABLE3["binary"]),
            Cell("table3", "Ours (Force-aware RGB-S)", "pick_place", "dp", "rgbs", paper=PAPER_TABLE3["force"]),
        ]
    if table == "table4":
        return [
            Cell("table4", f"{d} px", "pick_place", "dp", "rgbs", shift_224=d, paper=PAPER_TABLE4[d])
            for d in TABLE4_SHIFTS
        ]
    if table == "table5":
        return [
            Cell("table5", "Late Fusion", "pick_place", "dp", "rgbs_late", paper=PAPER_TABLE5["late"]),
            Cell("table5", "Intermediate", "pick_place", "dp", "rgbs_mid", paper=PAPER_TABLE5["mid"]),
            Cell("table5", "Ours (Early)", "pick_place", "dp", "rgbs", paper=PAPER_TABLE5["early"]),
        ]
    raise ValueError(f"table must be one of {TABLES}, got {table!r}")


def cell_config(cell: Cell, preset: str, runs_dir: str | None = None, sets: Sequence[str] = ()):
    """The cell's TrainConfig: the preset's layer for (task, head, fusion), the variant, `sets`;
    named `<task>_<head>_<fusion>[_binary][_<preset>]` (the seeds add `_seed<s>`)."""
    from rgbs_jax.config import load_config

    extra = [f"runs_dir={json.dumps(runs_dir)}"] if runs_dir is not None else []
    cfg = load_config(preset, None, [*cell.train_sets(), *extra, *sets])
    if cell.variant and not any(s.startswith("name=") for s in sets):
        suffix = "" if preset == "paper" else f"_{preset}"
        base = cfg.name[: -len(suffix)] if suffix and cfg.name.endswith(suffix) else cfg.name
        cfg = dataclasses.replace(cfg, name=f"{base}_{cell.variant}{suffix}")
    return cfg


# ----------------------------------------------------------------------------- running


def _final_results(run_dir: str, eval_dir: str, steps: int) -> dict | None:
    """The run's finished evaluation in `eval_dir` at its final step (None: not there yet)."""
    path = os.path.join(run_dir, eval_dir, "results.json")
    try:
        with open(path) as f:
            res = json.load(f)
    except (FileNotFoundError, ValueError):
        return None
    return res if res.get("step") == steps and res.get("episodes") else None


def _first_finished(places: Sequence[str], eval_dir: str, steps: int) -> tuple[str | None, dict | None]:
    """The first of `places` with a final evaluation in `eval_dir`, and that evaluation (None,
    None if none has one; the places after it are not read)."""
    return next(((p, r) for p in places if (r := _final_results(p, eval_dir, steps))), (None, None))


SEED_AXES = ("vmap", "loop")


def extra_conditions(cfg, conditions: Sequence[str]) -> tuple[str, ...]:
    """The `conditions` that the cell's own evaluation (cfg.eval.conditions) does not run."""
    return tuple(c for c in conditions if c not in cfg.eval.conditions)


def run_cell(
    cell: Cell,
    cfg,
    seeds: Sequence[int],
    *,
    progress: bool = True,
    seed_axis: str = "vmap",
    conditions: Sequence[str] = (),
    also: Sequence[str] = (),
) -> list[str]:
    """Trains the cell's seeds (if their final evaluation is missing) and evaluates them (the
    Table 4 shift as well); returns the run directories of the seeds not finished in `also`.
    Training and each evaluation record their job in the run's provenance.json
    (`rgbs_jax.provenance`: the command of the enclosing `provenance.cli_command`).

    also: directories of finished runs made elsewhere (`results/runs`, where `--import` puts
    them): a seed finished there is not trained again. Such runs (and any without checkpoints)
    keep the evaluations they came with; the shifted and extra-condition evaluations run only
    for runs with checkpoints here, the others read "not run" there.

    conditions: the table's conditions; those that the config's evaluation does not run (e.g.
    "occluded_after_touch") are evaluated afterwards, all seeds in one rollout, into
    `<run>/eval_<conditions>/` (`Cell.eval_dir`), unless that evaluation is there already.

    seed_axis: "vmap" trains the K seeds in one program (`train.train_seeds`); "loop" trains them
    one after the other (`train.train`, for a device on which the vmapped seed axis is slower
    than K runs, see `python -m rgbs_jax.bench.train --seeds`), then evaluates the K policies in
    one batched rollout (`evaluate.evaluate_runs`). Both give every seed the same run directory,
    checkpoints and evaluation."""
    from rgbs_jax import checkpoint as ckpt
    from rgbs_jax import evaluate as E
    from rgbs_jax import train as T

    if seed_axis not in SEED_AXES:
        raise ValueError(f"seed_axis must be one of {SEED_AXES}, got {seed_axis!r}")
    cfgs = T.seed_configs(cfg, seeds)
    steps = cfg.train.steps
    elsewhere = {}  # seed -> a finished run of it in `also`
    for c in cfgs:
        if not _final_results(c.run_dir, "eval", steps):
            found, _ = _first_finished([os.path.join(a, c.name) for a in also], "eval", steps)
            if found:
                elsewhere[c.train.seed] = found
    if elsewhere:
        print(
            f"[{cell.table}] {cell.label}: seed(s) {sorted(elsewhere)} finished in "
            f"{', '.join(sorted(set(os.path.dirname(p) for p in elsewhere.values())))}: not trained again",
            flush=True,
        )
    cfgs = [c for c in cfgs if c.train.seed not in elsewhere]
    todo = [c for c in cfgs if not _final_results(c.run_dir, "eval", steps)]
    if todo and seed_axis == "vmap":
        todo_seeds = [c.train.seed for c in todo]
        print(f"[{cell.table}] {cell.label}: training {cfg.name} seeds {todo_seeds}", flush=True)
        T.train_seeds(cfg, todo_seeds, progress=progress, run_eval=True, export=False)
    elif todo:
        for c in todo:
            print(f"[{cell.table}] {cell.label}: training {c.name} (seed {c.train.seed})", flush=True)
            T.train(c, progress=progress, run_eval=False, export=False)
        print(f"[{cell.table}] {cell.label}: evaluating {len(todo)} seed(s) in one rollout", flush=True)
        E.evaluate_runs([c.run_dir for c in todo], progress=progress)
    dirs = [c.run_dir for c in cfgs if ckpt.committed_steps(c.run_dir)]  # those that can be evaluated again
    if len(dirs) < len(cfgs):
        print(
            f"[{cell.table}] {cell.label}: {len(cfgs) - len(dirs)} finished run(s) without checkpoints "
            f"here: only their own evaluation counts",
            flush=True,
        )
    if not dirs:
        return [c.run_dir for c in cfgs]
    ev = cell.eval_dir(cfg.data.image_size)
    if ev != "eval" and not all(_final_results(d, ev, steps) for d in dirs):
        px = cell.shift_px(cfg.data.image_size)
        print(f"[{cell.table}] {cell.label}: evaluating {cfg.name} with {px} px random saliency shifts", flush=True)
        E.evaluate_runs(dirs, request=E.EvalRequest(random_shift=px), progress=progress)
    extra = extra_conditions(cfg, conditions)
    ev = cell.eval_dir(cfg.data.image_size, extra)
    if extra and not all(_final_results(d, ev, steps) for d in dirs):
        px = cell.shift_px(cfg.data.image_size)
        print(f"[{cell.table}] {cell.label}: evaluating {cfg.name} under {', '.join(extra)}", flush=True)
        E.evaluate_runs(dirs, request=E.EvalRequest(random_shift=px, conditions=extra), progress=progress)
    return [c.run_dir for c in cfgs]


def import_run(
    src: str, cells: Sequence[Cell], preset: str, runs_dir: str | None, note: str, sets: Sequence[str] = ()
) -> str:
    """Makes a run trained elsewhere (`python -m rgbs_jax.train ... --set train.seed=S`, another
    machine's outputs) a seed of the cell whose config it has: its config must equal the cell's
    (all but name and runs_dir; ValueError naming the fields otherwise) and its evaluation be
    final. Copies config.json, metrics.csv, curves.png and the eval*/ results into
    `<runs>/<cell name>_seed<S>/` with a provenance entry "imported" (`note`, the source path);
    an existing different run there is refused. Returns the new run directory."""
    import shutil

    from rgbs_jax import checkpoint as ckpt
    from rgbs_jax import train as T
    from rgbs_jax.config import resolve_stored

    with open(os.path.join(src, "config.json")) as f:
        old = json.load(f)
    seed = int(old.get("train", {}).get("seed", 0))
    matches = []
    for c in cells:
        cfg = T.seed_configs(cell_config(c, preset, runs_dir, sets), [seed])[0]
        if _same_experiment(resolve_stored(old), cfg.to_dict()):
            matches.append(cfg)
    if not matches:
        raise ValueError(
            f"{src}: its config is none of the cells' (preset {preset!r}, with {list(sets)}); "
            f"compare it with `python -m rgbs_jax.train --preset {preset} --print-config`"
        )
    cfg = matches[0]
    if not _final_results(src, "eval", cfg.train.steps):
        raise ValueError(f"{src}: no final evaluation (eval/results.json at step {cfg.train.steps})")
    dst = cfg.run_dir
    if os.path.exists(os.path.join(dst, "config.json")):
        with open(os.path.join(dst, "config.json")) as f:
            if not _same_experiment(resolve_stored(json.load(f)), cfg.to_dict()):
                raise ValueError(f"{dst} already holds a different run")
    os.makedirs(dst, exist_ok=True)
    for name in ("metrics.csv", "curves.png", "normalizer.json"):
        if os.path.exists(os.path.join(src, name)):
            shutil.copy2(os.path.join(src, name), os.path.join(dst, name))
    for entry in sorted(os.listdir(src)):
        if entry.startswith("eval") and os.path.isdir(os.path.join(src, entry)):
            os.makedirs(os.path.join(dst, entry), exist_ok=True)
            for name in ("results.json", "results.md", "success.png"):
                if os.path.exists(os.path.join(src, entry, name)):
                    shutil.copy2(os.path.join(src, entry, name), os.path.join(dst, entry, name))
    ckpt.write_json_atomic(os.path.join(dst, "config.json"), cfg.to_dict())
    prov = provenance.read(src)
    prov["imported"] = {
        "from": os.path.abspath(src),
        "name": old.get("name"),
        "note": note,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    ckpt.write_json_atomic(os.path.join(dst, PROVENANCE), prov)
    return dst


def _same_experiment(a: dict, b: dict) -> bool:
    """Two resolved configs describe the same run: every field equal but the name and the
    runs directory (train.steps included: the schedule spans it)."""

    def strip(d):
        return {k: v for k, v in d.items() if k not in ("name", "runs_dir")}

    return strip(a) == strip(b)


# ----------------------------------------------------------------------------- results


@dataclasses.dataclass
class CellResult:
    """A cell's measured outcome per condition: per seed the episodes' successes."""

    cell: Cell
    runs: list  # [(seed, run_dir, results dict | None)]
    image_size: int

    def done(self) -> list:
        return [(s, d, r) for s, d, r in self.runs if r is not None]

    def episodes(self, condition: str) -> list[dict]:
        """The finished seeds' episodes under `condition`, each with its "seed" (for pairing)."""
        return [{**e, "seed": s} for s, _, r in self.done() for e in r["episodes"] if e["condition"] == condition]

    def outcomes(self, condition: str) -> list[np.ndarray]:
        return [
            np.asarray([e["success"] for e in r["episodes"] if e["condition"] == condition], bool)
            for _, _, r in self.done()
        ]

    def summary(self, condition: str) -> dict | None:
        """{"mean", "t", "bootstrap", "seeds": [(seed, rate, wilson)], "n"} in [0, 1]; None if not run."""
        pairs = [(s, o) for (s, _, _), o in zip(self.done(), self.outcomes(condition)) if o.size]
        if not pairs:
            return None
        outs = [o for _, o in pairs]
        rates = [float(o.mean()) for o in outs]
        seeds = [(s, float(o.mean()), stats.wilson_interval(int(o.sum()), o.size)) for s, o in pairs]
        return {
            "mean": float(np.mean(rates)),
            "t": stats.t_interval(rates),
            "bootstrap": stats.bootstrap_interval(outs),
            "seeds": seeds,
            "n": int(outs[0].size),
            "missing": len(self.runs) - len(outs),
        }


def collect(
    cell: Cell, cfg, seeds: Sequence[int], also: Sequence[str] = (), conditions: Sequence[str] = ()
) -> CellResult:
    """The cell's finished runs: each seed's run directory in the config's runs_dir, else in the
    directories `also` (e.g. `results/runs`, where runs made elsewhere were imported). The
    `conditions` that the run's own evaluation lacks are read from its `eval_<conditions>/`
    and their episodes added to its results (a seed without that evaluation lacks them)."""
    from rgbs_jax import train as T

    ev = cell.eval_dir(cfg.data.image_size)
    extra = extra_conditions(cfg, conditions)
    ev_extra = cell.eval_dir(cfg.data.image_size, extra)
    runs = []
    for c in T.seed_configs(cfg, seeds):
        places = [c.run_dir] + [os.path.join(d, c.name) for d in also]
        place, res = _first_finished(places, ev, cfg.train.steps)
        more = _final_results(place, ev_extra, cfg.train.steps) if extra and res else None
        if more is not None:
            res = {
                **res,
                "success": {
                    **res.get("success", {}),
                    **{k: v for k, v in more.get("success", {}).items() if k in extra},
                },
                "episodes": res["episodes"] + [e for e in more["episodes"] if e["condition"] in extra],
            }
        runs.append((c.train.seed, place or c.run_dir, res))
    return CellResult(cell, runs, cfg.data.image_size)


def results_dir(out: str, preset: str) -> str:
    """Where a preset's tables go: `out` for the GPU protocol (the committed tables), else
    `out/<preset>/` (a CPU smoke run never overwrites them), unless `out` already is that
    folder (`--out results/cpu` writes results/cpu/, not results/cpu/cpu/)."""
    if preset == "gpu" or os.path.basename(os.path.normpath(out)) == preset:
        return out
    return os.path.join(out, preset)


def _pct(x) -> str:
    return f"{100 * x:.1f}"


def _interval(iv) -> str:
    return "-" if iv is None else f"[{_pct(iv[0])}, {_pct(iv[1])}]"


def _paper(cell: Cell, condition: str):
    """The paper's number for the cell under `condition` (it has normal and occluded only)."""
    if cell.paper is None or condition not in DEFAULT_CONDITIONS:
        return None
    return cell.paper[DEFAULT_CONDITIONS.index(condition)]


def reference_cell(results: list[CellResult], cell: Cell) -> CellResult | None:
    """The result of the cell that `cell` is compared with in the paired tests: RGB-S (fusion
    "rgbs", no variant, no shift) of the same task and head; None if there is none or it is `cell`."""
    for r in results:
        c = r.cell
        if (c.task, c.head, c.fusion, c.variant, c.shift_224) == (cell.task, cell.head, "rgbs", "", 0):
            return None if c == cell else r
    return None


def paired_tests(results: list[CellResult], conditions: Sequence[str]) -> list[dict]:
    """McNemar's exact tests (`stats.mcnemar_test`) of the table: per cell, each pair of
    `PAIRED_CONDITIONS` that the table has (e.g. occluded vs occluded_no_touch), and per condition
    the reference cell (RGB-S, `reference_cell`) against every other cell of its task and head.
    Episodes are paired by (seed, state): seed s of one side with seed s of the other, pooled over
    the seeds. [{"task", "head", "a", "b": "<label> <condition>", **the test}], pairs without a
    common (seed, state) left out."""
    out = []

    def add(ra, ca, rb, cb):
        xa, xb = stats.paired_episodes(ra.episodes(ca), rb.episodes(cb), key=("seed", "index"))
        if xa:
            out.append(
                {
                    "task": ra.cell.task,
                    "head": ra.cell.head,
                    "a": f"{ra.cell.label} {ca}",
                    "b": f"{rb.cell.label} {cb}",
                    **stats.mcnemar_test(xa, xb),
                }
            )

    for r in results:
        for ca, cb in PAIRED_CONDITIONS:
            if ca in conditions and cb in conditions:
                add(r, ca, r, cb)
    for c in conditions:
        for r in results:
            ref = reference_cell(results, r.cell)
            if ref is not None:
                add(ref, c, r, c)
    return out


def paired_tests_markdown(tests: list[dict]) -> list[str]:
    """The "Paired tests" section's lines (none without tests)."""
    if not tests:
        return []
    lines = [
        "",
        "## Paired tests",
        "",
        "McNemar's exact test (two-sided binomial on the discordant pairs) of A against B on the states "
        "both ran, paired by (seed, state) and pooled over the seeds: within a seed both sides have the "
        'same initial states and, per state, the same sampling noise (`rgbs_jax.evaluate`). "A only": '
        "the pairs in which A succeeded and B failed.",
        "",
        "| Task | Policy | A | B | pairs | A only | B only | A - B (points) | p |",
        "|---|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for t in tests:
        lines.append(
            f"| {t['task']} | {HEAD_LABELS.get(t['head'], t['head'])} | {t['a']} | {t['b']} | {t['n']} "
            f"| {t['a_only']} | {t['b_only']} | {100 * t['diff']:+.1f} | {t['p_value']:.3g} |"
        )
    return lines


def table_markdown(
    table: str,
    results: list[CellResult],
    preset: str,
    seeds: Sequence[int],
    conditions: Sequence[str] = DEFAULT_CONDITIONS,
) -> str:
    """The table's markdown: a summary grid, then the intervals of every cell and condition."""
    lines = [
        f"# {TITLES[table]}",
        "",
        f"Preset `{preset}`, seeds {', '.join(map(str, seeds))}; success rate in %, mean over seeds "
        f"(the paper's single-run number in parentheses). Written by `python -m rgbs_jax.tables` "
        f"({time.strftime('%Y-%m-%d')}); per-episode results in `{table}/`.",
        "",
    ]
    tasks = list(dict.fromkeys(r.cell.task for r in results))
    by_task = table == "table1"
    head = "| Policy | Variant |" + "".join(
        f" {t if by_task else ''} {CONDITION_LABELS[c]} |" for t in (tasks if by_task else [""]) for c in conditions
    )
    lines += [head.replace("  ", " "), "|---|---|" + "---:|" * (len(conditions) * (len(tasks) if by_task else 1))]
    rows: dict = {}
    for r in results:
        rows.setdefault((r.cell.head, r.cell.label), {})[r.cell.task] = r
    for (h, label), per_task in rows.items():
        cells = []
        for t in tasks if by_task else [next(iter(per_task))]:
            r = per_task.get(t)
            for c in conditions:
                s = None if r is None else r.summary(c)
                paper = None if r is None else _paper(r.cell, c)
                ours = "not run" if s is None else _pct(s["mean"])
                cells.append(ours + ("" if paper is None else f" ({paper:.1f})"))
        lines.append(f"| {HEAD_LABELS.get(h, h)} | {label} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Intervals",
        "",
        "95 % intervals: t over the seeds' rates, a two-level bootstrap (seeds, then episodes), "
        "and each seed's rate with its Wilson interval.",
        "",
        "| Task | Policy | Variant | Condition | Ours | t (seeds) | bootstrap | per seed: rate [Wilson] "
        "| episodes | Paper |",
        "|---|---|---|---|---:|---|---|---|---:|---:|",
    ]
    for r in results:
        for c in conditions:
            s = r.summary(c)
            paper = "-" if _paper(r.cell, c) is None else f"{_paper(r.cell, c):.1f}"
            pre = f"| {r.cell.task} | {HEAD_LABELS.get(r.cell.head, r.cell.head)} | {r.cell.label} | {c} |"
            if s is None:
                lines.append(f"{pre} not run | | | | | {paper} |")
                continue
            per = "; ".join(f"s{sd}: {_pct(rate)} {_interval(w)}" for sd, rate, w in s["seeds"])
            if s["missing"]:
                per += f"; {s['missing']} seed(s) not run"
            lines.append(
                f"{pre} {_pct(s['mean'])} | {_interval(s['t'])} | {_interval(s['bootstrap'])} | {per} "
                f"| {s['n']} | {paper} |"
            )
    lines += paired_tests_markdown(paired_tests(results, conditions))
    lines += [
        "",
        "## Runs",
        "",
        "Where each cell's runs come from (`<run>/provenance.json`; the per-run JSON in "
        f"`{table}/` has the full record).",
        "",
    ]
    for r in results:
        done = r.done()
        if not done:
            continue
        origins = [run_origin(run_dir, res, r.cell.eval_dir(r.image_size)) for _, run_dir, res in done]
        seeds_txt = ", ".join(str(sd) for sd, _, _ in done)
        same = len(set(origins)) == 1
        desc = origins[0] if same else "; ".join(f"seed {sd}: {o}" for (sd, _, _), o in zip(done, origins))
        lines.append(
            f"- {r.cell.task} {HEAD_LABELS.get(r.cell.head, r.cell.head)} {r.cell.label} (seeds {seeds_txt}): {desc}"
        )
    return "\n".join(lines) + "\n"


def run_origin(run_dir: str, results: dict | None, eval_dir: str = "eval") -> str:
    """Where one seed's cell comes from, for the tables' "Runs" list: the job that trained it
    (or the import note), and the job that evaluated it into `eval_dir` when that is another one
    (results.json's own "provenance", else the run's provenance.json entry of that directory)."""
    prov = provenance.read(run_dir)
    trained = prov.get("imported") or prov.get("train")
    out = f"trained by {provenance.describe(trained)}"
    evaluated = (results or {}).get("provenance") or prov.get(eval_dir)
    if evaluated and (not trained or evaluated.get("command") != trained.get("command")):
        out += f"; evaluated ({eval_dir}) by {provenance.describe(evaluated)}"
    return out


def grouped_bars_png(
    path: str, results: list[CellResult], title: str, conditions: Sequence[str] = DEFAULT_CONDITIONS
) -> str:
    """Grouped bars (one group per cell, one bar per condition: the mean over seeds) with
    interval whiskers (the t interval over seeds, else the bootstrap interval), each seed's rate
    as a dot, the paper's number as a black tick; "not run" cells are labelled so (matplotlib,
    `rgbs_jax.plots`). Returns the path."""
    import textwrap

    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from rgbs_jax import plots

    n, k = len(results), max(len(conditions), 1)
    width = max(6.0, 0.42 * k * n + 2.0)
    fig, axes = plots.figure(width, 4.4)
    ax = axes[0, 0]
    bw = 0.8 / k
    labels = []
    for i, r in enumerate(results):
        for j, c in enumerate(conditions):
            x = i - 0.4 + bw * (j + 0.5)
            s = r.summary(c)
            if s is None:
                ax.text(x, 1.5, "not run", rotation=90, ha="center", va="bottom", fontsize=7, color="0.45")
            else:
                ax.bar(x, 100 * s["mean"], width=bw * 0.92, color=plots.rgb(CONDITION_COLORS.get(c, (120, 120, 120))))
                iv = s["t"] or s["bootstrap"]
                ax.errorbar(
                    x,
                    100 * s["mean"],
                    yerr=[[100 * (s["mean"] - iv[0])], [100 * (iv[1] - s["mean"])]],
                    fmt="none",
                    ecolor="black",
                    elinewidth=1.0,
                    capsize=2.5,
                )
                if len(s["seeds"]) > 1:
                    ax.plot(
                        [x] * len(s["seeds"]),
                        [100 * rate for _, rate, _ in s["seeds"]],
                        "o",
                        markersize=2.5,
                        color="white",
                        markeredgecolor="black",
                        markeredgewidth=0.6,
                    )
            if _paper(r.cell, c) is not None:
                ax.plot(
                    [x - bw * 0.46, x + bw * 0.46],
                    [_paper(r.cell, c)] * 2,
                    color="black",
                    linewidth=2.5,
                    solid_capstyle="butt",
                )
        label = textwrap.fill(r.cell.label, 14)
        if r.cell.table == "table1":
            label += "\n" + textwrap.fill(f"{HEAD_LABELS.get(r.cell.head, r.cell.head)} {r.cell.task}", 14)
        labels.append(label)
    ax.set_xticks(range(n), labels, fontsize=8)
    ax.set_xlim(-0.6, n - 0.4)
    plots.percent_axis(ax)
    ax.set_title(textwrap.fill(title, int(width * 11)), fontsize=10, loc="left")
    handles = [
        Patch(color=plots.rgb(CONDITION_COLORS.get(c, (120, 120, 120))), label=CONDITION_LABELS.get(c, c))
        for c in conditions
    ]
    handles += [
        Line2D([], [], color="black", linewidth=2.5, label="paper"),
        Line2D(
            [],
            [],
            color="black",
            linewidth=1.0,
            marker="_",
            markersize=6,
            label="95 % interval (t over seeds; bootstrap if one)",
        ),
        Line2D(
            [],
            [],
            linestyle="none",
            marker="o",
            markersize=3.5,
            color="white",
            markeredgecolor="black",
            label="one seed",
        ),
    ]
    fig.legend(
        handles=handles, loc="outside lower center", ncols=3 if width < 8 else len(handles), fontsize=7.5, frameon=False
    )
    return plots.save_png(fig, path)


def write_table(
    table: str,
    results: list[CellResult],
    out_dir: str,
    preset: str,
    seeds: Sequence[int],
    conditions: Sequence[str] = DEFAULT_CONDITIONS,
) -> str:
    """`<out>/<table>.md`, `<out>/<table>.png` and `<out>/<table>/<run>.json`; returns the .md path."""
    from rgbs_jax import checkpoint as ckpt

    os.makedirs(os.path.join(out_dir, table), exist_ok=True)
    for r in results:
        for seed, run_dir, res in r.done():
            prov = provenance.read(run_dir)
            try:
                with open(os.path.join(run_dir, "config.json")) as f:
                    config = json.load(f)
            except (FileNotFoundError, ValueError):
                config = None
            name = os.path.basename(os.path.normpath(run_dir))
            if r.cell.shift_224:
                name += f"_random_shift{r.cell.shift_px(r.image_size)}px"
            ckpt.write_json_atomic(
                os.path.join(out_dir, table, f"{name}.json"),
                {
                    "table": table,
                    "cell": dataclasses.asdict(r.cell),
                    "seed": seed,
                    "run_dir": run_dir,
                    "provenance": prov,
                    "config": config,
                    "results": res,
                },
            )
    md = os.path.join(out_dir, f"{table}.md")
    tmp = md + ".tmp"
    with open(tmp, "w") as f:
        f.write(table_markdown(table, results, preset, seeds, conditions))
    os.replace(tmp, md)
    grouped_bars_png(os.path.join(out_dir, f"{table}.png"), results, f"{TITLES[table]}, preset {preset}", conditions)
    return md


# ----------------------------------------------------------------------------- CLI


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m rgbs_jax.tables",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("tables", nargs="+", choices=(*TABLES, "all"), help="which tables")
    p.add_argument("--tasks", nargs="+", default=["pick_place"], help="Table 1's tasks (or 'all')")
    p.add_argument("--heads", nargs="+", default=["dp"], help="Table 1's heads (or 'all')")
    p.add_argument("--fusions", nargs="+", default=list(TABLE1_FUSIONS), help="Table 1's fusions")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="seeds of every cell (default 0 1 2)")
    p.add_argument("--preset", help="training protocol (default: 'gpu' on a GPU, 'cpu' without one)")
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a field of every cell's config (e.g. eval.episodes=20)",
    )
    p.add_argument("--runs-dir", help="where the runs go (default: the config's, runs/)")
    p.add_argument(
        "--out",
        default="results",
        help="where the tables go (default results/; presets other than gpu in <out>/<preset>/ unless "
        "<out> already ends in <preset>); "
        "finished runs are also looked for in <out>/runs/ (imported ones)",
    )
    p.add_argument("--report-only", action="store_true", help="write the tables from the runs on disk; train nothing")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument(
        "--seed-axis",
        choices=SEED_AXES,
        default="vmap",
        help="train a cell's seeds in one program (vmap, default) or one after the other "
        "(loop), evaluated in one rollout either way",
    )
    p.add_argument(
        "--import",
        dest="imports",
        nargs="+",
        default=[],
        metavar="RUN",
        help="first make these run directories (trained elsewhere, with a final evaluation) seeds of the "
        "cells whose config they have; implies --report-only",
    )
    p.add_argument("--import-note", default="", help="recorded with each imported run (machine, GPU, commit)")
    p.add_argument(
        "--conditions",
        nargs="+",
        choices=CONDITIONS,
        help="the tables' conditions (default: Table 1 normal occluded occluded_no_touch, the others "
        "normal occluded, the paper's); one that the cells' evaluation does not run (occluded_no_touch: "
        "touch removed from the policy's input; occluded_after_touch: the mask from the first touch on) "
        "is evaluated after training into <run>/eval_<conditions>/ and gets its own column; the "
        "paired tests (McNemar) follow the intervals",
    )
    a = p.parse_args(argv)
    import jax

    from rgbs_jax.config import HEADS, PRESETS, TASKS

    tables = list(TABLES) if "all" in a.tables else list(dict.fromkeys(a.tables))
    given = None if a.conditions is None else list(dict.fromkeys(a.conditions))
    conditions = {t: given or list(TABLE_CONDITIONS[t]) for t in TABLES}
    tasks = list(TASKS) if a.tasks == ["all"] else a.tasks
    heads = list(HEADS) if a.heads == ["all"] else a.heads
    for name, vals, allowed in (
        ("--tasks", tasks, TASKS),
        ("--heads", heads, HEADS),
        ("--fusions", a.fusions, TABLE1_FUSIONS),
    ):
        bad = [v for v in vals if v not in allowed]
        if bad:
            print(f"error: {name} must be among {list(allowed)}, got {bad}", file=sys.stderr)
            return 2
    named = [x for x in a.sets if x.split("=", 1)[0].strip() == "name"]
    if named:
        print(
            f"error: --set {named[0]}: every cell names its own runs (<task>_<head>_<fusion>...); "
            f"use --runs-dir to keep a job's runs apart",
            file=sys.stderr,
        )
        return 2
    preset = a.preset or ("cpu" if jax.default_backend() == "cpu" else "gpu")
    if preset not in PRESETS:
        print(f"error: --preset must be one of {PRESETS}, got {preset!r}", file=sys.stderr)
        return 2
    from rgbs_jax import train as T

    try:
        T.seed_configs(_probe_config(preset, a.sets), a.seeds)
    except (ValueError, TypeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cells = {t: table_cells(t, tasks, heads, a.fusions) for t in tables}
    configs = {}
    try:
        for t in tables:
            for c in cells[t]:
                configs[(t, c)] = cell_config(c, preset, a.runs_dir, a.sets)
    except (ValueError, TypeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    if a.imports:
        all_cells = list(dict.fromkeys(c for t in tables for c in cells[t]))
        for src in a.imports:
            try:
                dst = import_run(src, all_cells, preset, a.runs_dir, a.import_note, a.sets)
            except (ValueError, FileNotFoundError) as e:
                print(f"error: --import: {e}", file=sys.stderr)
                return 2
            print(f"imported {src} -> {dst}")
        a.report_only = True

    def report():
        for t in tables:
            res = [
                collect(c, configs[(t, c)], a.seeds, also=[os.path.join(a.out, "runs")], conditions=conditions[t])
                for c in cells[t]
            ]
            md = write_table(t, res, results_dir(a.out, preset), preset, a.seeds, conditions[t])
            paired = paired_tests_markdown(paired_tests(res, conditions[t]))
            if paired:
                print(f"{t}:" + "\n".join(paired[1:]))
            print(f"wrote {md}")

    if not a.report_only:
        # training order: each distinct configuration once (Table 1's RGB-S serves all four tables),
        # evaluated under the conditions of every table that has it
        todo: dict = {}
        for t in tables:
            for c in cells[t]:
                key = (configs[(t, c)].name, c.shift_224)
                cell, cfg, conds = todo.get(key, (c, configs[(t, c)], []))
                todo[key] = (cell, cfg, list(dict.fromkeys([*conds, *conditions[t]])))
        for c, cfg, conds in todo.values():
            with provenance.cli_command("rgbs_jax.tables", argv):  # what each run records
                run_cell(
                    c,
                    cfg,
                    a.seeds,
                    progress=not a.no_progress,
                    seed_axis=a.seed_axis,
                    conditions=conds,
                    also=[os.path.join(a.out, "runs")],
                )
            report()  # after every cell: a cut job leaves the tables of what finished
    report()
    return 0


def _probe_config(preset: str, sets: Sequence[str]):
    """The base config with the user's --set (validates them once, with a clear error)."""
    from rgbs_jax.config import load_config

    return load_config(preset, None, list(sets))


if __name__ == "__main__":
    sys.exit(main())
