"""Slow: the whole job on a tiny config: train -> evaluate (normal + occluded) -> export."""

import json
import os

import pytest
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import train as T


@pytest.mark.slow
def test_train_evaluate_export(tmp_path, env_factory):
    ds = write_dataset(tmp_path / "demos.zarr")
    cfg = tiny_cfg(tmp_path, ds, "eval.sampler=ddim", "eval.num_inference_steps=2", name="e2e")
    out = T.train(cfg, progress=False,
                  eval_overrides={"env": env_factory("pick_place"), "episodes": 1, "steps": 4,
                                  "videos": 1, "video_every": 2})
    run = tmp_path / "e2e"
    assert out["step"] == cfg.train.steps
    res = json.loads((run / "eval" / "results.json").read_text())
    assert set(res["success"]) == {"normal", "occluded"} and res["step"] == cfg.train.steps
    assert "| DP | Ours (RGB-S) |" in out["eval"]["table_md"]
    assert sorted(os.listdir(run / "eval" / "videos")) == ["normal_0.gif", "occluded_0.gif"]
    try:
        import rgbs_jax.export  # noqa: F401
    except ImportError:
        pytest.skip("export module not present")
    assert (run / "policy.rgbs").exists()
