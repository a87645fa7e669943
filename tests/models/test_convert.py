"""torchvision -> Flax ResNet-18 conversion, weight-file formats and the converter CLI.

The reference activations come from torchvision itself (tests/fixtures/make_torchvision_fixture.py,
run once with torch outside this project's environment). torch is not a dependency: the tests that
need it run only when it is importable, or when RGBS_TORCH_PYTHON names a python with torch and
torchvision (used to regenerate full-network references in a temporary folder).
"""

from __future__ import annotations

import importlib.util
import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.models import convert
from rgbs_jax.models.convert import (
    graft_resnet18,
    load_safetensors,
    load_state_dict,
    load_torchvision_resnet18,
    save_safetensors,
    torchvision_to_flax,
)
from rgbs_jax.models.resnet import ResNet18, count_params

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
STEM_LAYER1 = FIXTURES / "torchvision_resnet18_stem_layer1.npz"
GENERATOR = FIXTURES / "make_torchvision_fixture.py"
HAS_TORCH = importlib.util.find_spec("torch") is not None and importlib.util.find_spec("torchvision") is not None
TORCH_PYTHON = sys.executable if HAS_TORCH else os.environ.get("RGBS_TORCH_PYTHON")


def _fixture(path=STEM_LAYER1):
    z = np.load(path)
    sd = {k[3:]: z[k] for k in z.files if k.startswith("sd/")}
    return sd, {k: z[k] for k in z.files if not k.startswith("sd/")}


def _nhwc(a):
    return np.asarray(a).transpose(0, 2, 3, 1)


def _load_keys_module():
    spec = importlib.util.spec_from_file_location("torchvision_keys", FIXTURES / "torchvision_keys.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_keys = _load_keys_module()
torchvision_resnet18_keys, _random_state_dict = _keys.torchvision_resnet18_keys, _keys.random_state_dict


# ----------------------------------------------------------------------------- against torchvision


def test_stem_and_layer1_match_torchvision_fixture():
    sd, ref = _fixture()
    v = torchvision_to_flax(sd)
    x = jnp.asarray(_nhwc(ref["input_nchw"]))  # (2, 37, 45, 3): odd sizes test the paddings
    model = ResNet18()
    stem_only = {c: {k: t for k, t in d.items() if k in ("conv1", "bn1")} for c, d in v.items()}
    y_stem = model.apply(stem_only, x, stop_at="stem")
    y_l1 = model.apply(v, x, stop_at="layer1")
    assert y_stem.shape == _nhwc(ref["out_stem"]).shape == (2, 10, 12, 64)
    np.testing.assert_allclose(y_stem, _nhwc(ref["out_stem"]), atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(y_l1, _nhwc(ref["out_layer1"]), atol=5e-5, rtol=1e-5)


def test_handwritten_key_list_agrees_with_torchvision_fixture():
    sd, _ = _fixture()
    ours = {
        k: v
        for k, v in torchvision_resnet18_keys().items()
        if k.startswith(("conv1.", "bn1.", "layer1.")) and not k.endswith("num_batches_tracked")
    }
    assert {k: tuple(v.shape) for k, v in sd.items()} == ours


def test_fixture_is_small():
    assert STEM_LAYER1.stat().st_size < 2_000_000


@pytest.mark.slow
@pytest.mark.skipif(TORCH_PYTHON is None, reason="needs torch+torchvision (or RGBS_TORCH_PYTHON)")
def test_full_network_matches_torchvision(tmp_path):
    out = tmp_path / "full.npz"
    subprocess.run([TORCH_PYTHON, str(GENERATOR), "--full", "--out", str(out)], check=True)
    sd, ref = _fixture(out)
    v = torchvision_to_flax(sd)
    assert count_params(v["params"]) == 11_176_512
    y = jax.jit(ResNet18().apply)(v, jnp.asarray(_nhwc(ref["input_nchw"])))
    np.testing.assert_allclose(y, _nhwc(ref["out_layer4"]), atol=1e-4, rtol=1e-4)


@pytest.mark.skipif(not HAS_TORCH, reason="reading .pth needs torch in this environment")
def test_pth_to_npz_cli(tmp_path):
    pth, npz = tmp_path / "resnet18.pth", tmp_path / "resnet18.npz"
    subprocess.run(
        [sys.executable, str(GENERATOR), "--full", "--out", str(tmp_path / "ref.npz"), "--pth", str(pth)],
        check=True,
    )
    assert convert.main(["--in", str(pth), "--out", str(npz)]) == 0
    sd_ref, _ = _fixture(tmp_path / "ref.npz")
    sd = load_state_dict(npz)
    for k, v in sd_ref.items():
        np.testing.assert_array_equal(sd[k], v)
    a = load_torchvision_resnet18(pth)
    b = load_torchvision_resnet18(npz)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)


# ----------------------------------------------------------------------------- mapping


def test_full_state_dict_maps_to_flax_trunk_layout():
    sd = _random_state_dict()
    v = torchvision_to_flax(sd)
    shapes = jax.eval_shape(ResNet18().init, jax.random.PRNGKey(0), jnp.zeros((1, 64, 64, 3)))
    got = jax.tree_util.tree_map(lambda a: a.shape, v)
    want = jax.tree_util.tree_map(lambda a: a.shape, dict(shapes))
    assert got == want
    assert count_params(v["params"]) == 11_176_512
    # OIHW -> HWIO, and BN leaves to the right collections
    np.testing.assert_array_equal(
        v["params"]["layer2_0"]["downsample_conv"]["kernel"][0, 0], sd["layer2.0.downsample.0.weight"][:, :, 0, 0].T
    )
    np.testing.assert_array_equal(v["params"]["conv1"]["kernel"][2, 5, 1], sd["conv1.weight"][:, 1, 2, 5])
    np.testing.assert_array_equal(v["batch_stats"]["layer3_1"]["bn2"]["var"], sd["layer3.1.bn2.running_var"])
    np.testing.assert_array_equal(v["params"]["layer4_0"]["downsample_bn"]["scale"], sd["layer4.0.downsample.1.weight"])


def test_unknown_keys_are_refused():
    with pytest.raises(ValueError, match="layer5.0.conv1.weight"):
        torchvision_to_flax({"layer5.0.conv1.weight": np.zeros((1, 1, 3, 3))})
    with pytest.raises(ValueError, match="conv1.weight"):
        torchvision_to_flax({"conv1.weight": np.zeros((64, 3))})


def test_graft_into_rgbs_encoder_zero_saliency_slice(tmp_path):
    from rgbs_jax.models.encoder import ImageEncoder

    sd = _random_state_dict(1)
    path = tmp_path / "resnet18.npz"
    np.savez(path, **sd)
    trunk = load_torchvision_resnet18(path)
    rgb = jnp.zeros((1, 64, 64, 3))
    shapes = jax.eval_shape(ImageEncoder(mode="early").init, jax.random.PRNGKey(0), rgb, rgb[..., 0])
    v = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), dict(shapes))
    new, n = graft_resnet18(v, trunk)
    assert n == 1
    k4 = np.asarray(new["params"]["trunk"]["conv1"]["kernel"])
    np.testing.assert_array_equal(k4[:, :, :3], np.asarray(trunk["params"]["conv1"]["kernel"]))
    assert np.all(k4[:, :, 3] == 0)
    np.testing.assert_array_equal(new["batch_stats"]["trunk"]["bn1"]["mean"], sd["bn1.running_mean"])
    # Non-trunk parameters are left alone.
    np.testing.assert_array_equal(new["params"]["out"]["kernel"], 0)
    # A trunk cut at layer3 (FusionConfig.last_stage) takes every stage it has.
    cut = jax.eval_shape(ImageEncoder(mode="early", last_stage="layer3").init, jax.random.PRNGKey(0), rgb, rgb[..., 0])
    new3, n3 = graft_resnet18(jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), dict(cut)), trunk)
    assert n3 == 1 and "layer4_0" not in new3["params"]["trunk"]
    np.testing.assert_array_equal(
        new3["params"]["trunk"]["layer3_1"]["conv2"]["kernel"], trunk["params"]["layer3_1"]["conv2"]["kernel"]
    )
    # A GroupNorm or narrower trunk cannot take these weights.
    bad = jax.eval_shape(ImageEncoder(width=16).init, jax.random.PRNGKey(0), rgb)
    with pytest.raises(ValueError, match="shape"):
        graft_resnet18(jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape), dict(bad)), trunk)


# ----------------------------------------------------------------------------- formats


def test_safetensors_round_trip_and_layout(tmp_path):
    rng = np.random.default_rng(0)
    tensors = {
        "a.weight": rng.standard_normal((3, 4, 5)).astype(np.float32),
        "b": rng.standard_normal((7,)).astype(np.float16),
        "c": np.arange(6, dtype=np.int64).reshape(2, 3),
        "d": np.array([1, 0, 1], dtype=np.bool_),
        "e": rng.integers(0, 255, (2, 2), dtype=np.uint8),
        "scalar": np.array(3.5, np.float64),
    }
    path = tmp_path / "t.safetensors"
    save_safetensors(path, tensors, metadata={"format": "pt"})
    back = load_safetensors(path)
    assert set(back) == set(tensors)
    for k, v in tensors.items():
        assert back[k].dtype == v.dtype and back[k].shape == v.shape
        np.testing.assert_array_equal(back[k], v)
    # The byte layout, parsed by hand: u64 LE header size, JSON header (8-byte aligned), buffers.
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    assert n % 8 == 0
    header = json.loads(raw[8 : 8 + n])
    assert header["__metadata__"] == {"format": "pt"}
    info = header["a.weight"]
    assert info["dtype"] == "F32" and info["shape"] == [3, 4, 5]
    b, e = info["data_offsets"]
    np.testing.assert_array_equal(
        np.frombuffer(raw[8 + n + b : 8 + n + e], "<f4").reshape(3, 4, 5), tensors["a.weight"]
    )


def test_safetensors_reads_bf16_written_by_hand(tmp_path):
    values = np.array([1.0, -2.5, 0.15625, 30720.0], np.float32)  # exactly representable in bf16
    bf16 = (values.view(np.uint32) >> 16).astype("<u2").tobytes()
    header = json.dumps({"w": {"dtype": "BF16", "shape": [2, 2], "data_offsets": [0, len(bf16)]}}).encode()
    path = tmp_path / "bf16.safetensors"
    path.write_bytes(struct.pack("<Q", len(header)) + header + bf16)
    np.testing.assert_array_equal(load_safetensors(path)["w"], values.reshape(2, 2))


def test_corrupt_safetensors_are_refused(tmp_path):
    p = tmp_path / "bad.safetensors"
    p.write_bytes(struct.pack("<Q", 1000) + b"{}")
    with pytest.raises(ValueError, match="header length"):
        load_safetensors(p)
    header = json.dumps({"w": {"dtype": "F32", "shape": [4], "data_offsets": [0, 64]}}).encode()
    p.write_bytes(struct.pack("<Q", len(header)) + header + b"\0" * 16)
    with pytest.raises(ValueError, match="data_offsets"):
        load_safetensors(p)


def test_cli_npz_to_safetensors_and_back(tmp_path, capsys):
    out = tmp_path / "stem_layer1.safetensors"
    # The fixture stores keys under "sd/"; write a plain state-dict .npz first.
    sd, _ = _fixture()
    src = tmp_path / "sd.npz"
    np.savez(src, **sd)
    assert convert.main(["--in", str(src), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    back = load_state_dict(out)
    assert set(back) == set(sd)
    for k in sd:
        np.testing.assert_array_equal(back[k], sd[k])
    a, b = load_torchvision_resnet18(src), load_torchvision_resnet18(out)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    with pytest.raises(SystemExit):
        convert.main(["--in", str(src), "--out", str(tmp_path / "x.pt")])


def test_missing_file_and_torch_free_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        load_state_dict(tmp_path / "nope.npz")
    bad = tmp_path / "w.bin"
    bad.write_bytes(b"0")
    with pytest.raises(ValueError, match=r"\.bin"):
        load_state_dict(bad)
    if not HAS_TORCH:
        pth = tmp_path / "w.pth"
        pth.write_bytes(b"0")
        with pytest.raises(ImportError, match="convert"):
            load_state_dict(pth)


def test_cli_runs_as_module(tmp_path):
    sd, _ = _fixture()
    src, out = tmp_path / "sd.npz", tmp_path / "out.npz"
    np.savez(src, **sd)
    r = subprocess.run(
        [sys.executable, "-m", "rgbs_jax.models.convert", "--in", str(src), "--out", str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "trunk params" in r.stdout and out.is_file()


def test_trunk_made_here_round_trips_through_torchvision_layout(tmp_path):
    """A ResNet-18 made here (width 64, frozen BatchNorm: the layout of ImageNet's file) written
    as a torchvision state dict and loaded back by the torchvision loader: every variable equal
    and in its place (same tree)."""
    from rgbs_jax.models.convert import flax_to_torchvision
    from rgbs_jax.models.resnet import ResNet18

    x = jnp.zeros((1, 64, 64, 3))
    shapes = jax.eval_shape(ResNet18(in_channels=3, norm="batch").init, jax.random.PRNGKey(2), x)
    # Random values everywhere (BN statistics too), so a swapped or transposed entry is caught.
    leaves, tree = jax.tree_util.tree_flatten(dict(shapes))
    rng = np.random.default_rng(0)
    v = jax.tree_util.tree_unflatten(tree, [rng.normal(size=s.shape).astype(np.float32) for s in leaves])
    sd = flax_to_torchvision(v)
    assert len(sd) == 122 - 2 - 20  # torchvision's 122 tensors without fc (2) and num_batches_tracked (20)
    assert sd["layer2.0.downsample.0.weight"].shape == (128, 64, 1, 1)
    for suffix in (".npz", ".safetensors"):
        path = tmp_path / f"trunk{suffix}"
        convert.save_state_dict(path, sd)
        back = load_torchvision_resnet18(path)
        for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(v)):
            np.testing.assert_array_equal(a, b)
        assert jax.tree_util.tree_structure(back) == tree
    with pytest.raises(ValueError, match="input channels"):
        flax_to_torchvision({"params": {"conv1": {"kernel": np.zeros((7, 7, 4, 64))}}})
