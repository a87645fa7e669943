"""The ONNX export (`rgbs_jax.onnx_export`, jax2onnx) run with onnxruntime gives the jax.export
artifact's actions for the same key: the noise drawn on the host from the key and passed in."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CROP, RENDER_SIZE

pytest.importorskip(
    "jax2onnx",
    reason="the ONNX export needs the 'onnx' extra (jax2onnx, onnx), installed in an "
    "environment of its own: jax2onnx pins orbax-checkpoint < 0.11.37 (docs/deploy.md)",
)
pytest.importorskip("onnxruntime", reason="running the ONNX export needs onnxruntime (the 'onnx' extra)")

# Measured: actions within 4.2e-6 rad, saliency within 2.4e-7 of the jax.export artifact's (float32
# rounding); bench/raw/2026-12-18-cpu-session22/s22-users/NOTES.md.
ACTION_TOL = 2e-4  # rad, the runtime round trip's tolerance


@pytest.mark.slow  # the conversion unrolls the denoising chain: minutes on the 2-core CPU
def test_onnx_actions_match_the_jax_export_artifact(exported, tmp_path):
    import jax
    from test_runtime_roundtrip import _calibration_from_sim, _sim_scene

    from rgbs_jax.onnx_export import export_onnx
    from rgbs_jax.runtime import RuntimePolicy
    from rgbs_jax.runtime.onnx import OnnxPolicy

    path = tmp_path / "policy.onnx"
    m = export_onnx(
        exported.config,
        exported.variables,
        exported.normalizer,
        task="pick_place",
        saliency_config=exported.saliency,
        image_size=RENDER_SIZE,
        camera_names=("front", "side"),
        kinematic_chain=exported.chain,
        out_path=path,
        augment=CROP,
        variant="constant",
        constant_sigma=6.0,
    )
    assert m["sampler"]["name"] == "ddim" and list(m["inputs"])[-1] == "noise_init"  # DDIM eta 0
    cams, _ = _sim_scene(exported, [exported.home])
    calib = _calibration_from_sim(cams)
    onnx_policy = OnnxPolicy(path, calib)
    rt = RuntimePolicy(exported.path, calib, saliency_width="constant", streaming=False)
    np.testing.assert_allclose(onnx_policy.cameras["K"], np.asarray(rt._cams["K"]), rtol=1e-6)
    rs = np.random.default_rng(0)
    T = exported.config.obs_horizon
    q = (exported.home + rs.normal(0, 0.05, (T, 22))).astype(np.float32)
    tactile = np.zeros((T, 44), np.float32)
    tactile[:, :32] = rs.uniform(0.2, 3.0, (T, 32))
    rgb = rs.integers(0, 256, (T, 2, RENDER_SIZE, RENDER_SIZE, 3), dtype=np.uint8)
    for seed in (0, 1):
        key = np.asarray(jax.random.key_data(jax.random.key(seed, impl="threefry2x32")))
        want = rt.infer(rgb, q, tactile, key)
        got = onnx_policy.infer(rgb, q, tactile, key)
        assert want["saliency"].max() > 0.1  # the nodes are seen
        np.testing.assert_allclose(got["saliency"], want["saliency"], atol=1e-5)
        np.testing.assert_allclose(got["action"], want["action"], atol=ACTION_TOL)
    other = onnx_policy.infer(rgb, q, tactile, noise=onnx_policy.sampler_noise(np.array([5, 5], np.uint32)))
    assert np.abs(other["action"] - got["action"]).max() > 1e-3  # the noise input matters
    with pytest.raises(ValueError, match="either key"):
        onnx_policy.infer(rgb, q, tactile)
