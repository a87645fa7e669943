"""`diagnostics.encoder_dependence`: the image encoder's live output units and how much its output
changes without the RGB or the saliency, on a tiny fusion whose answers are known by construction
(the zero-init saliency slice, output biases that kill or saturate every unit)."""

from __future__ import annotations

import jax
import pytest
from rgbs_fusion_testutil import KEY, TINY
from rgbs_fusion_testutil import random_obs as _obs

from rgbs_jax import diagnostics as D
from rgbs_jax.models.fusion import FusionConfig, make_fusion


def _init(name, **kw):
    cfg = FusionConfig(name=name, **{**TINY, **kw})
    model = make_fusion(cfg)
    obs = _obs(cfg, 2, 2, seed=3)
    variables = jax.jit(lambda o: model.init({"params": KEY, "dropout": KEY}, o, train=False))(obs)
    return model, dict(variables), obs


def _with_out_bias(variables, value):
    """Every visual-encoder output unit's bias (`ImageEncoder.out`) set to `value`."""

    def fill(path, x):
        name = jax.tree_util.keystr(path)
        return x.at[:].set(value) if "visual_encoder" in name and name.endswith("['out']['bias']") else x

    return jax.tree_util.tree_map_with_path(fill, variables)


@pytest.fixture(scope="module")
def rgbs():
    return _init("rgbs")


def test_zero_init_saliency_slice_passes_nothing(rgbs):
    model, variables, obs = rgbs
    r = D.encoder_dependence(model, variables, obs)
    assert r["units"] == TINY["feature_dim"]  # one encoder shared by the cameras
    assert 0 <= r["alive_units"] <= r["units"] and 0.0 <= r["positive_fraction"] <= 1.0
    assert r["change_without_saliency"] == 0.0  # the paper's zero init: S does not reach the output
    assert r["change_without_rgb"] > 0.0


def test_biases_that_saturate_or_kill_every_unit(rgbs):
    model, variables, obs = rgbs
    on = D.encoder_dependence(model, _with_out_bias(variables, 1e6), obs)
    assert (on["alive_units"], on["positive_fraction"]) == (on["units"], 1.0)
    off = D.encoder_dependence(model, _with_out_bias(variables, -1e6), obs)
    assert (off["alive_units"], off["positive_fraction"]) == (0, 0.0)
    assert off["change_without_rgb"] == 0.0 and off["change_without_saliency"] == 0.0  # a blind encoder


def test_a_nonzero_saliency_slice_reaches_the_output(rgbs):
    """The stem's S input weights (zero at init) set to its red channel's: the output now depends on S."""
    model, variables, obs = rgbs
    found = []

    def fill(path, x):
        name = jax.tree_util.keystr(path)
        if "visual_encoder" in name and name.endswith("['kernel']") and x.ndim == 4 and x.shape[-2] == 4:
            found.append(name)
            return x.at[..., 3, :].set(x[..., 0, :])
        return x

    r = D.encoder_dependence(model, jax.tree_util.tree_map_with_path(fill, variables), obs)
    assert found and r["change_without_saliency"] > 0.0


def test_report_line():
    m = {"windows": 4, "mae": 0.1, "mean_mae": 0.5, "hold_mae": 0.2}
    res = {
        "run_dir": "/r",
        "step": 7,
        "head": "dp",
        "fusion": "rgbs",
        "before": 8,
        "splits": {
            "train": {
                "episodes": 3,
                "all": m,
                "encoder": {
                    "units": 16,
                    "alive_units": 5,
                    "positive_fraction": 0.125,
                    "change_without_rgb": 0.31,
                    "change_without_saliency": 1e-4,
                },
            }
        },
    }
    assert (
        "train: image encoder 5 / 16 output units alive (positive fraction 0.125); its output changes by "
        "without rgb 0.31, without saliency 0.0001"
    ) in D.format_report(res)
