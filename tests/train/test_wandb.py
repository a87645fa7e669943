"""The optional Weights & Biases logger (`train.wandb`, `rgbs_jax.metrics.open_wandb`), run in
offline mode and read back with wandb's own reader of its run log (`wandb leet inspect --json`,
the records of `<run>/wandb/offline-run-*/run-<id>.wandb`) and PyAV (the logged video)."""

from __future__ import annotations

import csv
import glob
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from rgbs_jax import metrics


def _wandb_records(run_dir) -> list[dict]:
    """The records of the run directory's one offline W&B run, decoded by wandb itself."""
    logs = glob.glob(os.path.join(run_dir, "wandb", "offline-run-*", "run-*.wandb"))
    assert len(logs) == 1, logs
    out = subprocess.run(
        [sys.executable, "-m", "wandb", "leet", "inspect", "--json", logs[0]],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return [json.loads(line) for line in out.stdout.splitlines() if line.strip()]


def _history(records) -> dict[int, dict]:
    rows: dict[int, dict] = {}
    for r in records:
        if r["type"] == "history":
            item = r["history"]["item"]
            rows.setdefault(int(item["_step"]), {}).update(item)
    return rows


def _media(row: dict, key: str) -> dict:
    """A media value of a history row ({"_type", "path", ...}; the reader flattens it to "key.field")."""
    return {k[len(key) + 1 :]: v for k, v in row.items() if k.startswith(key + ".")}


def _offline(monkeypatch, tmp_path):
    pytest.importorskip("wandb", reason="the W&B logger needs the 'wandb' extra")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_CONFIG_DIR", str(tmp_path / "wandb_config"))  # no ~/.config/wandb


def test_metrics_config_and_eval_media_reach_the_wandb_run(tmp_path, monkeypatch):
    _offline(monkeypatch, tmp_path)
    from rgbs_jax.video import read_mp4, write_mp4

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    config = {"name": "wb", "train": {"steps": 7, "wandb": "rgbs-test"}, "policy": {"fusion": "rgbs"}}
    run = metrics.open_wandb("rgbs-test", str(run_dir), name="wb", config=config)
    run_id = (run_dir / metrics.WANDB_ID_FILE).read_text().strip()
    assert run.id == run_id
    with metrics.MetricsLogger(str(run_dir), wandb_run=run) as log:
        log.log(10, {"train/loss_mean": 0.5, "train/grad_norm": 2.0})
        log.log(20, {"train/loss_mean": 0.25})
        log.log(20, {"eval/success_normal": 0.75})
    eval_dir = run_dir / "eval"
    (eval_dir / "videos").mkdir(parents=True)
    frames = np.random.default_rng(0).integers(0, 256, (6, 32, 48, 3), dtype=np.uint8)
    write_mp4(eval_dir / "videos" / "normal_0.mp4", frames, fps=10)
    from PIL import Image

    Image.fromarray(frames[0]).save(eval_dir / "success.png")
    keys = metrics.log_eval_media(run, str(eval_dir), 20)
    assert keys == ["eval/success_chart", "eval/video/normal_0"]
    run.finish()

    records = _wandb_records(run_dir)
    (start,) = [r["run"] for r in records if r["type"] == "run"]
    assert start["run_id"] == run_id and start["display_name"] == "wb" and start["project"] == "rgbs-test"
    assert start["config"]["update"]["train"] == {"steps": 7, "wandb": "rgbs-test"}
    rows = _history(records)
    assert sorted(rows) == [10, 20]
    assert rows[10]["train/loss_mean"] == 0.5 and rows[10]["train/grad_norm"] == 2.0
    assert rows[20]["train/loss_mean"] == 0.25 and rows[20]["eval/success_normal"] == 0.75
    video = _media(rows[20], "eval/video/normal_0")
    assert video["_type"] == "video-file"
    (logged,) = glob.glob(os.path.join(run_dir, "wandb", "offline-run-*", "files", video["path"]))
    assert read_mp4(logged).shape == frames.shape  # PyAV decodes the copy W&B keeps
    assert _media(rows[20], "eval/success_chart")["_type"] == "image-file"

    # a resumed training reopens the same W&B run (its id from <run>/wandb_id)
    again = metrics.open_wandb("rgbs-test", str(run_dir), name="wb", config=config)
    assert again.id == run_id
    again.finish()


def test_wandb_off_by_default_and_a_clear_error_without_the_package(tmp_path, monkeypatch):
    from rgbs_jax.config import TrainConfig, config_diffs, load_config

    cfg = load_config("cpu")
    assert cfg.train.wandb is None
    assert metrics.open_wandb(None, str(tmp_path), name="x", config={}) is None
    assert not (tmp_path / metrics.WANDB_ID_FILE).exists()
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb -> ImportError
    with pytest.raises(ImportError, match=r"train\.wandb='proj'.*pip install '\.\[wandb\]'"):
        metrics.open_wandb("proj", str(tmp_path), name="x", config={})
    with pytest.raises(ValueError, match="train.wandb"):
        TrainConfig.from_dict({**cfg.to_dict(), "train": {**cfg.to_dict()["train"], "wandb": ""}})
    on = load_config("cpu", sets=["train.wandb=proj"])
    assert on.train.wandb == "proj"
    assert config_diffs(cfg.to_dict(), on.to_dict()) == []  # a resume may switch W&B on or off


@pytest.mark.slow  # a tiny training job with periodic and final evaluation
def test_training_job_logs_to_wandb(tmp_path, monkeypatch, env_factory):
    _offline(monkeypatch, tmp_path)
    from rgbs_train_testutil import tiny_cfg, write_dataset

    from rgbs_jax import train as T

    ds = write_dataset(tmp_path / "demos.zarr")
    cfg = tiny_cfg(
        tmp_path,
        ds,
        "eval.sampler=ddim",
        "eval.num_inference_steps=2",
        "train.eval_every=2",
        "train.save_every=2",
        "train.log_every=1",
        "train.wandb=rgbs-test",
        name="wb_job",
    )
    T.train(
        cfg,
        progress=False,
        export=False,
        eval_overrides={"env": env_factory("pick_place"), "episodes": 1, "steps": 4, "videos": 1, "video_every": 2},
    )
    run = tmp_path / "wb_job"
    records = _wandb_records(run)
    (start,) = [r["run"] for r in records if r["type"] == "run"]
    assert start["config"]["update"]["name"] == "wb_job"
    assert start["config"]["update"]["train"]["steps"] == cfg.train.steps
    rows = _history(records)
    with open(run / "metrics.csv") as f:
        csv_rows = list(csv.DictReader(f))
    for r in csv_rows:  # every metrics.csv value is in the W&B history at its step
        for k, v in r.items():
            if k != "step" and v not in ("", None):
                assert rows[int(r["step"])][k] == pytest.approx(float(v), rel=1e-6), (r["step"], k)
    assert rows[cfg.train.steps]["eval/success_normal"] is not None
    for c in ("normal", "occluded"):
        assert _media(rows[cfg.train.steps], f"eval/video/{c}_0")["_type"] == "video-file"
    (finish,) = [r for r in records if r["type"] == "exit"]
    assert finish["exit"].get("exit_code", 0) == 0
