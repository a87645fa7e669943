"""Slow: the whole job on a tiny config: train (with periodic evaluation choosing the best
checkpoint by success) -> final evaluation (normal + occluded) -> export."""

import csv
import json
import os

import pytest
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import train as T


@pytest.mark.slow
def test_train_evaluate_export(tmp_path, env_factory):
    ds = write_dataset(tmp_path / "demos.zarr")
    cfg = tiny_cfg(
        tmp_path,
        ds,
        "eval.sampler=ddim",
        "eval.num_inference_steps=2",
        "train.eval_every=2",
        "train.best_by=success",
        "train.save_every=1",
        "train.keep=1",
        name="e2e",
    )
    out = T.train(
        cfg,
        progress=False,
        eval_overrides={"env": env_factory("pick_place"), "episodes": 1, "steps": 4, "videos": 1, "video_every": 2},
    )
    run = tmp_path / "e2e"
    assert out["step"] == cfg.train.steps
    res = json.loads((run / "eval" / "results.json").read_text())
    assert set(res["success"]) == {"normal", "occluded"} and res["step"] == cfg.train.steps
    assert "| DP | Ours (RGB-S) |" in out["eval"]["table_md"]
    assert sorted(os.listdir(run / "eval" / "videos")) == ["normal_0.mp4", "occluded_0.mp4"]
    # periodic evaluation at steps 2 and 4: success recorded in those checkpoints and the CSV
    metas = {s: ckpt.read_meta(run / "checkpoints" / str(s)) for s in (2, 4) if (run / "checkpoints" / str(s)).is_dir()}
    assert 4 in metas and all(m["success"] is not None for m in metas.values())
    best = ckpt.best_step(run, "success")
    kept = sorted(int(p) for p in os.listdir(run / "checkpoints") if p.isdigit())
    assert kept == sorted({4, best})
    with open(run / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("eval/success_normal")]
    assert [int(r["step"]) for r in rows] == [2, 4]
    try:
        import rgbs_jax.export  # noqa: F401
    except ImportError:
        pytest.skip("export module not present")
    assert (run / "policy.rgbs").exists()


@pytest.mark.slow
def test_periodic_evaluation_serves_the_final_one(tmp_path, env_factory):
    """best_by=loss: the last step is evaluated once, by the final evaluation, which reuses the
    periodic evaluations' compiled rollout (compile_s 0) and logs its success at that step."""
    ds = write_dataset(tmp_path / "demos.zarr")
    cfg = tiny_cfg(
        tmp_path,
        ds,
        "eval.sampler=ddim",
        "eval.num_inference_steps=2",
        "train.eval_every=2",
        "train.save_every=2",
        name="e2e_loss",
    )
    out = T.train(
        cfg,
        progress=False,
        export=False,
        eval_overrides={"env": env_factory("pick_place"), "episodes": 1, "steps": 4, "videos": 0},
    )
    run = tmp_path / "e2e_loss"
    res = json.loads((run / "eval" / "results.json").read_text())
    assert res["step"] == cfg.train.steps == 4 and res["compile_s"] == 0.0
    assert ckpt.read_meta(run / "checkpoints" / "2")["success"] is not None
    assert ckpt.read_meta(run / "checkpoints" / "4")["success"] is None  # not evaluated twice
    with open(run / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("eval/success_normal")]
    assert [int(r["step"]) for r in rows] == [2, 4]
    assert out["eval"]["success"] == {c: float(rows[-1][f"eval/success_{c}"]) for c in ("normal", "occluded")}
