"""Training metrics: `<run>/metrics.csv` (one row per log step) and TensorBoard events `<run>/tb/`.

Host-side only (called from the Python training loop, never inside jit). TensorBoard needs
`tensorboardX`; without it only the CSV is written (a notice is printed once). On resume, rows at
after the resumed step (the checkpoint's) are dropped from the CSV, so it never holds a step twice.
"""

from __future__ import annotations

import csv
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
