"""Training metrics: `<run>/metrics.csv` (one row per log step) and TensorBoard events `<run>/tb/`.

Host-side only (called from the Python training loop, never inside jit). TensorBoard needs
`tensorboardX`; without it only the CSV is written (a notice is printed once). On resume, rows at
after the resumed step (the checkpoint's) are dropped from the CSV, so it never holds a step twice.
"""

from __future__ import annotations

import csv
import math
import os
from typing import Mapping


class MetricsLogger:
    """Appends scalar metrics to a CSV and TensorBoard event files.

    Args:
      run_dir: the run directory.
      resume_step: drop CSV rows with step > this (None: keep all).
    """

    def __init__(self, run_dir: str, resume_step: int | None = None):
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

    def flush(self) -> None:
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()

    def __enter__(self) -> "MetricsLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_metrics(run_dir: str) -> list[dict]:
    """The rows of `<run>/metrics.csv` as dicts of floats (empty cells left out)."""
    path = os.path.join(run_dir, "metrics.csv")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no metrics.csv in run directory {run_dir!r}")
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in r.items() if v not in ("", None)} for r in csv.DictReader(f)]


# (panel title, [(metric, label, colour)], log scale)
CURVE_PANELS = (
    ("training loss", [("train/loss_mean", "loss (mean over the log interval)", (40, 80, 200))], True),
    ("open-loop action error (MAE, normalized)", [
        ("val/open_loop_mae_train", "policy, training windows", (40, 80, 200)),
        ("val/open_loop_mae_heldout", "policy, held-out episodes", (220, 120, 30)),
        ("val/mean_action_mae_train", "mean action, training", (120, 120, 120)),
        ("val/mean_action_mae_heldout", "mean action, held-out", (180, 180, 180)),
        ("val/hold_action_mae_train", "hold the last action, training", (90, 160, 90)),
        ("val/hold_action_mae_heldout", "hold the last action, held-out", (150, 200, 150))], False),
    ("touch effect on actions (mean |a - a without touch|, windows with contact)", [
        ("val/touch_effect_train", "training windows", (40, 80, 200)),
        ("val/touch_effect_heldout", "held-out episodes", (220, 120, 30)),
        ("val/touch_effect_decision_correct_train", "before a correction (training)", (200, 60, 60)),
        ("val/touch_effect_decision_accept_train", "before an accept (training)", (140, 60, 160))], False),
    ("visual encoder output units alive (positive for some window's image)", [
        ("val/encoder_alive_units_train", "training windows", (40, 80, 200)),
        ("val/encoder_alive_units_heldout", "held-out episodes", (220, 120, 30)),
        ("val/encoder_units", "all units", (150, 150, 150))], False),
    ("closed-loop success", [("eval/success_normal", "normal", (40, 80, 200)),
                             ("eval/success_occluded", "occluded", (200, 60, 60)),
                             ("eval/success_occluded_after_touch", "occluded after touch", (225, 160, 40))], False),
)


def plot_curves(run_dir: str, out: str | None = None) -> str | None:
    """Learning curves of a run as a PNG (default `<run>/curves.png`), drawn with PIL: the loss,
    the open-loop action error beside the mean-action baseline, and closed-loop success when
    the run evaluated during training. Panels without data are left out; returns the path, or
    None when metrics.csv has no rows."""
    return plot_panels(read_metrics(run_dir), CURVE_PANELS, out or os.path.join(run_dir, "curves.png"))


def plot_panels(rows: list[dict], panels, out: str) -> str | None:
    """Line panels as a PNG drawn with PIL: `rows` are dicts with "step" and metric values,
    `panels` (title, [(metric, label, RGB colour)], log scale) like `CURVE_PANELS`. Series without
    data are left out; returns `out`, or None when nothing is left to draw."""
    from PIL import Image, ImageDraw
    panels = [(t, [(k, lab, c) for k, lab, c in series if any(k in r for r in rows)], log)
              for t, series, log in panels]
    panels = [p for p in panels if p[1]]
    if not rows or not panels:
        return None
    W, H, ml, mr, mt, mb = 640, 220, 64, 16, 28, 58
    img = Image.new("RGB", (W, H * len(panels)), "white")
    d = ImageDraw.Draw(img)
    steps = [r["step"] for r in rows]
    x_max = max(steps) or 1
    for j, (title, series, log) in enumerate(panels):
        y0 = j * H
        vals = [r[k] for k, _, _ in series for r in rows if k in r]
        lo, hi = (min(vals), max(vals))
        if log:
            vals_pos = [v for v in vals if v > 0] or [1.0]
            lo, hi = math.log10(min(vals_pos)), math.log10(max(vals_pos))
        if title.startswith("closed"):
            lo, hi = 0.0, 1.0
        elif not log:
            lo = 0.0
        if hi - lo < 1e-12:
            hi = lo + 1.0
        sx = lambda s: ml + (W - ml - mr) * s / x_max  # noqa: E731
        sy = lambda v: y0 + mt + (H - mt - mb) * (1 - ((math.log10(v) if log else v) - lo) / (hi - lo))  # noqa: E731
        d.text((ml, y0 + 6), title, fill="black")
        d.rectangle([ml, y0 + mt, W - mr, y0 + H - mb], outline="black")
        for f in (0.0, 0.5, 1.0):
            v = lo + f * (hi - lo)
            label = f"{10 ** v:.3g}" if log else f"{v:.3g}"
            y = y0 + mt + (H - mt - mb) * (1 - f)
            d.text((4, y - 6), label, fill="black")
        d.text((ml, y0 + H - mb + 4), "0", fill="black")
        d.text((W - mr - 40, y0 + H - mb + 4), f"step {int(x_max)}", fill="black")
        for i, (k, lab, colour) in enumerate(series):
            pts = [(sx(r["step"]), sy(r[k])) for r in rows if k in r and (not log or r[k] > 0)]
            if len(pts) > 1:
                d.line(pts, fill=colour, width=2)
            for x, y in pts[-1:] if len(pts) > 1 else pts:
                d.ellipse([x - 3, y - 3, x + 3, y + 3], fill=colour)
            d.text((ml + 8 + (i % 2) * 290, y0 + H - mb + 18 + (i // 2) * 14), f"- {lab}", fill=colour)
    img.save(out)
    return out
