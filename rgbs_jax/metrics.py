"""Training metrics: `<run>/metrics.csv` (one row per log step), TensorBoard events `<run>/tb/`
and, optionally, a Weights & Biases run (`open_wandb`, `train.wandb`).

Host-side only (called from the Python training loop, never inside jit). TensorBoard needs
`tensorboardX`; without it only the CSV is written (a notice is printed once). On resume, rows at
after the resumed step (the checkpoint's) are dropped from the CSV, so it never holds a step twice.

Weights & Biases (the `wandb` extra, off by default): with `train.wandb = "<project>"` (or
`python -m rgbs_jax.train --wandb <project>`) each run directory also logs to a W&B run of that
project: the resolved config, every metric row, and after the final evaluation its videos and
success chart (`log_eval_media`). The W&B run's files go to `<run>/wandb/`, its id is kept in
`<run>/wandb_id` so that a resumed training continues the same W&B run, and wandb's own settings
apply (`WANDB_MODE=offline` logs without a network, `wandb sync <run>/wandb/offline-run-*` uploads
later; `WANDB_ENTITY`, `WANDB_API_KEY`).
"""

from __future__ import annotations

import csv
import glob
import math
import os
import secrets
from collections.abc import Mapping
from typing import Any

WANDB_ID_FILE = "wandb_id"  # <run>/wandb_id: the W&B run id, reused on resume


class MetricsLogger:
    """Appends scalar metrics to a CSV and TensorBoard event files.

    Args:
      run_dir: the run directory.
      resume_step: drop CSV rows with step > this (None: keep all).
      wandb_run: a W&B run (`open_wandb`) that gets every row too, or None. The logger does not
        finish it (its owner does, after the final evaluation's media).
    """

    def __init__(self, run_dir: str, resume_step: int | None = None, wandb_run=None):
        self._wandb = wandb_run
        self.csv_path = os.path.join(run_dir, "metrics.csv")
        self._fields: list[str] | None = None
        if os.path.exists(self.csv_path):
            with open(self.csv_path, newline="") as f:
                rows = list(csv.DictReader(f))
            if rows:
                self._fields = list(rows[0].keys())
            if resume_step is not None:
                rows = [r for r in rows if int(float(r["step"])) <= resume_step]
            self._rewrite(rows)
        try:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(os.path.join(run_dir, "tb"))
        except ImportError:  # optional dependency
            print("tensorboardX not installed: metrics go to metrics.csv only")
            self._tb = None

    def _rewrite(self, rows):
        tmp = self.csv_path + ".tmp"
        with open(tmp, "w", newline="") as f:
            if self._fields:
                w = csv.DictWriter(f, fieldnames=self._fields, extrasaction="ignore")
                w.writeheader()
                w.writerows(rows)
        os.replace(tmp, self.csv_path)

    def log(self, step: int, values: Mapping[str, float]) -> None:
        row = {"step": int(step), **{k: float(v) for k, v in values.items()}}
        if self._fields is None or any(k not in self._fields for k in row):
            old = []
            if self._fields is not None and os.path.exists(self.csv_path):
                with open(self.csv_path, newline="") as f:
                    old = list(csv.DictReader(f))
            self._fields = list(dict.fromkeys([*(self._fields or ["step"]), *row]))
            self._rewrite(old)
        with open(self.csv_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self._fields, extrasaction="ignore").writerow(row)
        if self._tb is not None:
            for k, v in values.items():
                self._tb.add_scalar(k, float(v), int(step))
        if self._wandb is not None:
            self._wandb.log({k: float(v) for k, v in values.items()}, step=int(step))

    def flush(self) -> None:
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _import_wandb(project):
    try:
        import wandb  # pylint: disable=import-outside-toplevel
    except ImportError as e:
        raise ImportError(
            f"config field train.wandb={project!r} asks for Weights & Biases logging, but wandb "
            f"cannot be imported ({e}): pip install '.[wandb]' (or leave train.wandb unset)"
        ) from None
    return wandb


def open_wandb(project: str | None, run_dir: str, *, name: str, config: Mapping[str, Any]):
    """The W&B run of a run directory (`wandb.init` in project `project`, named `name`, with the
    resolved `config`), or None when `project` is None (the default). Its files go to
    `<run_dir>/wandb/`; the id stored in `<run_dir>/wandb_id` is reused, so that a resumed training
    appends to the same W&B run (steps already logged there are not logged again: W&B ignores
    rows of a step below its last). ImportError naming the extra when wandb is not installed."""
    if project is None:
        return None
    wandb = _import_wandb(project)
    id_path = os.path.join(run_dir, WANDB_ID_FILE)
    run_id = None
    if os.path.exists(id_path):
        with open(id_path) as f:
            run_id = f.read().strip() or None
    if run_id is None:
        run_id = secrets.token_hex(4)  # W&B ids: letters and digits; 8 like wandb's own
        tmp = id_path + ".tmp"
        with open(tmp, "w") as f:
            f.write(run_id + "\n")
        os.replace(tmp, id_path)
    return wandb.init(
        project=project, name=name, id=run_id, resume="allow", dir=run_dir, config=dict(config), reinit="create_new"
    )


def log_eval_media(wandb_run, eval_dir: str, step: int) -> list[str]:
    """Logs an evaluation directory's videos (`videos/<condition>_<i>.mp4`, as
    `eval/video/<condition>_<i>`) and success chart (`success.png`, as `eval/success_chart`) to a
    W&B run at `step`; returns the keys logged (none without media or without a run)."""
    if wandb_run is None:
        return []
    wandb = _import_wandb(wandb_run.project)
    media = {}
    for path in sorted(glob.glob(os.path.join(eval_dir, "videos", "*.mp4"))):
        name = os.path.splitext(os.path.basename(path))[0]
        media[f"eval/video/{name}"] = wandb.Video(path, format="mp4", caption=name)
    chart = os.path.join(eval_dir, "success.png")
    if os.path.exists(chart):
        media["eval/success_chart"] = wandb.Image(chart)
    if media:
        wandb_run.log(media, step=int(step))
    return sorted(media)


def read_metrics(run_dir: str) -> list[dict]:
    """The rows of `<run>/metrics.csv` as dicts of floats (empty cells left out)."""
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no metrics.csv in run directory {run_dir!r}")
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in r.items() if v not in ("", None)} for r in csv.DictReader(f)]


# (panel title, [(metric, label, colour[, line style])], log scale); baselines dashed
CURVE_PANELS = (
    ("training loss", [("train/loss_mean", "loss (mean over the log interval)", (40, 80, 200))], True),
    (
        "open-loop action error (MAE, normalized)",
        [
            ("val/open_loop_mae_train", "policy, training windows", (40, 80, 200)),
            ("val/open_loop_mae_heldout", "policy, held-out episodes", (220, 120, 30)),
            ("val/mean_action_mae_train", "mean action, training", (120, 120, 120), "--"),
            ("val/mean_action_mae_heldout", "mean action, held-out", (180, 180, 180), "--"),
            ("val/hold_action_mae_train", "hold the last action, training", (90, 160, 90), ":"),
            ("val/hold_action_mae_heldout", "hold the last action, held-out", (150, 200, 150), ":"),
        ],
        False,
    ),
    (
        "touch effect on actions (mean |a - a without touch|, windows with contact)",
        [
            ("val/touch_effect_train", "training windows", (40, 80, 200)),
            ("val/touch_effect_heldout", "held-out episodes", (220, 120, 30)),
            ("val/touch_effect_decision_correct_train", "before a correction (training)", (200, 60, 60)),
            ("val/touch_effect_decision_accept_train", "before an accept (training)", (140, 60, 160)),
        ],
        False,
    ),
    (
        "visual encoder output units alive (positive for some window's image)",
        [
            ("val/encoder_alive_units_train", "training windows", (40, 80, 200)),
            ("val/encoder_alive_units_heldout", "held-out episodes", (220, 120, 30)),
            ("val/encoder_units", "all units", (150, 150, 150), "--"),
        ],
        False,
    ),
    (
        "closed-loop success",
        [
            ("eval/success_normal", "normal", (40, 80, 200)),
            ("eval/success_occluded", "occluded", (200, 60, 60)),
            ("eval/success_occluded_after_touch", "occluded after touch", (225, 160, 40)),
        ],
        False,
    ),
)


def plot_curves(run_dir: str, out: str | None = None) -> str | None:
    """Learning curves of a run as a PNG (default `<run>/curves.png`, matplotlib): the loss,
    the open-loop action error beside the mean-action baseline, and closed-loop success when
    the run evaluated during training. Panels without data are left out; returns the path, or
    None when metrics.csv has no rows."""
    return plot_panels(read_metrics(run_dir), CURVE_PANELS, out or os.path.join(run_dir, "curves.png"))


def plot_panels(rows: list[dict], panels, out: str) -> str | None:
    """Line panels, one above the other on a shared step axis, as a PNG (`rgbs_jax.plots`):
    `rows` are dicts with "step" and metric values, `panels` (title, [(metric, label, RGB
    colour[, matplotlib line style])], log scale) like `CURVE_PANELS`. A panel whose title
    starts with "closed-loop" is drawn in % on 0-100. Series without data are left out (as are non-positive values on a log
    axis); returns `out`, or None when nothing is left to draw."""
    from rgbs_jax import plots

    panels = [(t, [s for s in series if any(s[0] in r for r in rows)], log) for t, series, log in panels]
    panels = [p for p in panels if p[1]]
    if not rows or not panels:
        return None
    fig, axes = plots.figure(7.5, 2.3 * len(panels) + 0.3, nrows=len(panels), sharex=True)
    axes = axes[:, 0]
    for ax, (title, series, log) in zip(axes, panels):
        success = title.startswith("closed-loop")
        for k, lab, colour, *style in series:
            pts = [(r["step"], r[k]) for r in rows if k in r and math.isfinite(r[k]) and (not log or r[k] > 0)]
            if not pts:
                continue
            x, y = zip(*pts)
            y = [100 * v for v in y] if success else list(y)
            ax.plot(
                x,
                y,
                style[0] if style else "-",
                color=plots.rgb(colour),
                linewidth=1.6,
                label=lab,
                marker="o" if len(pts) <= 20 else None,
                markersize=3.5,
            )
        if log:
            ax.set_yscale("log")
        if success:
            plots.percent_axis(ax, "success")
        elif not log:
            ax.set_ylim(bottom=0)
        ax.set_title(title, fontsize=10, loc="left")
        ax.grid(color="0.9", linewidth=0.7)
        ax.legend(fontsize=8, loc="best", frameon=False, ncols=2 if len(series) > 2 else 1)
    from matplotlib.ticker import MaxNLocator

    axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[-1].set_xlabel("training step")
    axes[-1].set_xlim(left=0)
    return plots.save_png(fig, out)
