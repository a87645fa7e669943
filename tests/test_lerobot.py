"""LeRobot v3 export / import (rgbs_jax.data.lerobot) and the mp4 helper (rgbs_jax.video).

The exported files are read back with readers we did not write: pyarrow for the parquet files,
PyAV's decoder for the mp4s, json + numpy for info.json / stats.json; LeRobot's own reader where
the `lerobot` package imports (it does not in the default venv: skipped with the reason).
"""

from __future__ import annotations

import json
import math
from fractions import Fraction

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from envs.robot import constants as rc
from rgbs_jax.data import lerobot as lr
from rgbs_jax.data import storage
from rgbs_jax.video import psnr, read_mp4, write_mp4

CAMS = ("front", "side")
H, W, P = 32, 48, 6
LENGTHS = (7, 5, 9)
MIN_PSNR_DB = 35.0  # H.264 crf 18, yuv420p, on the smooth synthetic frames below


def _frames(rng, t, phase):
    """(t, C, H, W, 3) uint8 smooth moving gradients (a codec-friendly stand-in for renders)."""
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    out = np.empty((t, len(CAMS), H, W, 3), np.uint8)
    for i in range(t):
        for c in range(len(CAMS)):
            base = 128 + 60 * np.sin((xx + 2 * i + 5 * c + phase) / 9.0)[..., None] * np.array([1.0, 0.6, -0.8])
            base += 40 * np.cos((yy - i) / 7.0)[..., None]
            out[i, c] = np.clip(base, 0, 255).astype(np.uint8)
    return out


def _camera(c):
    th = 0.3 + 0.4 * c
    R = np.array([[math.cos(th), -math.sin(th), 0.0], [math.sin(th), math.cos(th), 0.0], [0.0, 0.0, 1.0]])
    K = np.array([[40.0, 0.0, (W - 1) / 2], [0.0, 40.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
    return K, R, np.array([0.1 * c, -0.2, 1.0])


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A 3-episode dataset of our format (random vectors, smooth frames, P = 6 contacts)."""
    path = tmp_path_factory.mktemp("lerobot") / "src.zarr"
    schema = storage.DatasetSchema(
        task="pick_place",
        camera_names=CAMS,
        image_size=(H, W),
        num_contacts=P,
        tactile_node_names=rc.TACTILE_NODE_NAMES,
        init_state_dim=5,
    )
    rng = np.random.default_rng(0)
    with storage.DatasetWriter(path, schema, {"source": "test"}, mode="x") as w:
        for e, t in enumerate(LENGTHS):
            cams = [_camera(c) for c in range(len(CAMS))]
            w.append_episode(
                {
                    "rgb": _frames(rng, t, 10 * e),
                    "proprio": rng.normal(size=(t, 22)),
                    "action": rng.normal(size=(t, 22)),
                    "tactile": rng.uniform(0, 3, size=(t, 44)),
                    "contact_pos": rng.normal(size=(t, P, 3)),
                    "contact_force": rng.normal(size=(t, P, 3)),
                    "contact_mag": rng.uniform(0, 2, size=(t, P)),
                    "contact_mask": rng.uniform(size=(t, P)) > 0.5,
                },
                {
                    "K": np.stack([c[0] for c in cams]),
                    "R": np.stack([c[1] for c in cams]),
                    "t": np.stack([c[2] for c in cams]),
                    "seed": 100 + e,
                    "init_state": rng.normal(size=5),
                },
            )
    return path


@pytest.fixture(scope="module")
def exported(source, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot_out") / "ds"
    lr.export_lerobot(source, out, progress=False)
    return out


def test_export_layout_and_parquet_read_by_pyarrow(source, exported):
    ds = storage.load_dataset(source)
    info = json.loads((exported / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert info["total_episodes"] == 3 and info["total_frames"] == sum(LENGTHS) and info["total_tasks"] == 1
    assert info["splits"] == {"train": "0:3"}
    f = info["features"]
    assert f["observation.state"] == {"dtype": "float32", "shape": [22], "names": list(rc.JOINT_NAMES)}
    assert f["observation.tactile"]["names"] == list(rc.TACTILE_NODE_NAMES)
    assert f["action"]["shape"] == [22]
    for cam in CAMS:
        v = f[f"observation.images.{cam}"]
        assert v["dtype"] == "video" and v["shape"] == [H, W, 3] and v["names"] == ["height", "width", "channels"]
        assert v["info"]["video.codec"] == "h264" and v["info"]["video.fps"] == 20
        assert v["info"]["video.pix_fmt"] == "yuv420p"
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert f[k]["shape"] == [1]
    table = pq.read_table(exported / "data/chunk-000/file-000.parquet")
    assert table.num_rows == sum(LENGTHS)
    np.testing.assert_array_equal(np.stack(table.column("observation.state").to_pylist()), ds.data["proprio"])
    np.testing.assert_array_equal(np.stack(table.column("observation.tactile").to_pylist()), ds.data["tactile"])
    np.testing.assert_array_equal(np.stack(table.column("action").to_pylist()), ds.data["action"])
    ep_index = table.column("episode_index").to_numpy()
    frame_index = table.column("frame_index").to_numpy()
    np.testing.assert_array_equal(ep_index, np.repeat(np.arange(3), LENGTHS))
    np.testing.assert_array_equal(frame_index, np.concatenate([np.arange(n) for n in LENGTHS]))
    np.testing.assert_allclose(table.column("timestamp").to_numpy(), frame_index / 20.0, atol=1e-7)
    np.testing.assert_array_equal(table.column("index").to_numpy(), np.arange(sum(LENGTHS)))
    eps = pq.read_table(exported / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["length"] for e in eps] == list(LENGTHS) and eps[0]["tasks"] == ["pick_place"]
    assert [e["dataset_from_index"] for e in eps] == [0, 7, 12]
    assert [e["videos/observation.images.front/from_timestamp"] for e in eps] == [0.0, 7 / 20, 12 / 20]
    np.testing.assert_array_equal(np.asarray(eps[1]["cameras/side/K"]), ds.episodes["K"][1, 1])
    tasks = pq.read_table(exported / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == ["pick_place"] and tasks.column("task_index").to_pylist() == [0]


def test_export_videos_decoded_by_pyav_match_frames(source, exported):
    ds = storage.load_dataset(source)
    for c, cam in enumerate(CAMS):
        path = exported / f"videos/observation.images.{cam}/chunk-000/file-000.mp4"
        with av.open(str(path)) as container:
            s = container.streams.video[0]
            frames = [(fr.pts * fr.time_base, fr.to_ndarray(format="rgb24")) for fr in container.decode(s)]
        assert [float(t) for t, _ in frames] == pytest.approx(np.arange(sum(LENGTHS)) / 20.0, abs=1e-9)
        decoded = np.stack([x for _, x in frames])
        assert psnr(decoded, ds.data["rgb"][:, c]) > MIN_PSNR_DB


def test_stats_json_against_numpy(source, exported):
    ds = storage.load_dataset(source)
    stats = json.loads((exported / "meta/stats.json").read_text())
    for key, ours in (("observation.state", "proprio"), ("observation.tactile", "tactile"), ("action", "action")):
        x = ds.data[ours].astype(np.float64)
        s = stats[key]
        np.testing.assert_allclose(s["min"], x.min(0), rtol=1e-6)
        np.testing.assert_allclose(s["max"], x.max(0), rtol=1e-6)
        np.testing.assert_allclose(s["mean"], x.mean(0), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(s["std"], x.std(0), rtol=1e-6)
        assert s["count"] == [sum(LENGTHS)]
        q = np.stack([s[k] for k in lr.QUANTILE_KEYS])
        assert (
            (np.diff(q, axis=0) >= -1e-12).all()
            and (q[0] >= x.min(0) - 1e-9).all()
            and (q[-1] <= x.max(0) + 1e-9).all()
        )
    for c, cam in enumerate(CAMS):
        s = stats[f"observation.images.{cam}"]
        img = ds.data["rgb"][:, c].astype(np.float64) / 255.0
        assert np.asarray(s["mean"]).shape == (3, 1, 1)
        np.testing.assert_allclose(np.asarray(s["mean"])[:, 0, 0], img.mean((0, 1, 2)), rtol=1e-9)
        np.testing.assert_allclose(np.asarray(s["std"])[:, 0, 0], img.std((0, 1, 2)), rtol=1e-6)
        np.testing.assert_allclose(np.asarray(s["max"])[:, 0, 0], img.max((0, 1, 2)))
    assert stats["frame_index"]["max"] == [8.0]


def test_histogram_quantiles_approach_numpy_on_a_large_sample():
    x = np.random.default_rng(2).normal(size=(20000, 3))
    st = lr.vector_stats(x)
    for k, q in zip(lr.QUANTILE_KEYS, lr.QUANTILES):
        np.testing.assert_allclose(st[k], np.quantile(x, q, axis=0), atol=5e-3)
    assert lr.sample_indices(40) == list(range(40)) and len(lr.sample_indices(400)) == 100


def test_round_trip_exact_vectors_and_frames_within_codec_error(source, exported, tmp_path):
    back = lr.import_lerobot(exported, tmp_path / "back.zarr", progress=False)
    a, b = storage.load_dataset(source), storage.load_dataset(back)
    assert b.schema == a.schema
    np.testing.assert_array_equal(b.episode_ends, a.episode_ends)
    for key in ("proprio", "action", "tactile", "contact_pos", "contact_force", "contact_mag", "contact_mask"):
        np.testing.assert_array_equal(b.data[key], a.data[key], err_msg=key)
    for key in ("K", "R", "t", "seed", "init_state", "length"):
        np.testing.assert_array_equal(b.episodes[key], a.episodes[key], err_msg=key)
    for c in range(len(CAMS)):
        assert psnr(b.data["rgb"][:, c], a.data["rgb"][:, c]) > MIN_PSNR_DB
    assert b.metadata["saliency_source"] == "contacts" and b.metadata["source"] == "test"


def test_import_reads_av1_videos_as_lerobot_encodes_them(source, exported, tmp_path):
    """LeRobot's default codec is AV1 (libsvtav1, g=2, crf=30, preset 12): re-encode the videos so."""
    av1 = tmp_path / "av1"
    lr.shutil.copytree(exported, av1)
    for path in sorted(av1.glob("videos/*/chunk-*/file-*.mp4")):
        frames = read_mp4(path)
        with av.open(str(path), "w") as c:
            s = c.add_stream("libsvtav1", rate=20, options={"g": "2", "crf": "30", "preset": "12"})
            s.width, s.height, s.pix_fmt = W, H, "yuv420p"
            for f in frames:
                for packet in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                    c.mux(packet)
            for packet in s.encode(None):
                c.mux(packet)
    back = storage.load_dataset(lr.import_lerobot(av1, tmp_path / "back.zarr", progress=False))
    a = storage.load_dataset(source)
    for c in range(len(CAMS)):
        assert psnr(back.data["rgb"][:, c], a.data["rgb"][:, c]) > 30.0
    np.testing.assert_array_equal(back.data["action"], a.data["action"])
    assert back.metadata["lerobot_tasks"] == ["pick_place"]


def test_files_roll_over_at_the_size_limits(source, tmp_path, monkeypatch):
    """Tiny size limits: every episode starts new data / video files, as LeRobot rolls them over."""
    monkeypatch.setattr(lr, "DATA_FILES_SIZE_IN_MB", 1e-4)
    monkeypatch.setattr(lr, "VIDEO_FILES_SIZE_IN_MB", 1e-4)
    out = lr.export_lerobot(source, tmp_path / "rolled", progress=False)
    assert sorted(p.name for p in (out / "data/chunk-000").iterdir()) == [f"file-00{i}.parquet" for i in range(3)]
    assert len(list(out.glob("videos/observation.images.side/chunk-000/*.mp4"))) == 3
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["data/file_index"] for e in eps] == [0, 1, 2]
    assert [e["videos/observation.images.front/from_timestamp"] for e in eps] == [0.0, 0.0, 0.0]
    assert [e["dataset_from_index"] for e in eps] == [0, 7, 12]
    a, b = (
        storage.load_dataset(source),
        storage.load_dataset(lr.import_lerobot(out, tmp_path / "b.zarr", progress=False)),
    )
    np.testing.assert_array_equal(b.data["contact_pos"], a.data["contact_pos"])
    assert psnr(b.data["rgb"], a.data["rgb"]) > MIN_PSNR_DB


def test_refusals_name_the_field(source, exported, tmp_path):
    with pytest.raises(FileExistsError, match="exists; pass overwrite"):
        lr.export_lerobot(source, exported, progress=False)
    bad = tmp_path / "bad"
    lr.shutil.copytree(exported, bad)
    info = json.loads((bad / "meta/info.json").read_text())
    info["features"]["observation.state"]["shape"] = [23]
    (bad / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"'observation.state' has shape \[23\]"):
        lr.import_lerobot(bad, tmp_path / "x.zarr", progress=False)
    info["features"]["observation.state"]["shape"] = [22]
    del info["features"]["observation.tactile"]
    (bad / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="'observation.tactile' is missing"):
        lr.import_lerobot(bad, tmp_path / "x.zarr", progress=False)
    info = json.loads((exported / "meta/info.json").read_text())
    info["fps"] = 30
    (bad / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"frame 1 has timestamp 0.050000 s .*fps 30"):
        lr.import_lerobot(bad, tmp_path / "x.zarr", progress=False)
    (bad / "meta/info.json").write_text((exported / "meta/info.json").read_text())
    extras = (bad / lr.EXTRAS_PATH).read_text()
    (bad / lr.EXTRAS_PATH).unlink()
    with pytest.raises(ValueError, match="dataset.json .* is missing"):
        lr.import_lerobot(bad, tmp_path / "x.zarr", task="pick_place", progress=False)
    (bad / lr.EXTRAS_PATH).write_text(extras)
    lr.shutil.rmtree(bad / lr.CONTACTS_DIR)
    with pytest.raises(ValueError, match="lacks.*--saliency nodes"):
        lr.import_lerobot(bad, tmp_path / "x.zarr", saliency="contacts", progress=False)
    assert not (tmp_path / "x.zarr").exists()
    assert not list(tmp_path.glob(".x.zarr*"))  # no temp directory left behind
    held = lr._locked(tmp_path / "busy")  # another process writing the same output
    try:
        with pytest.raises(RuntimeError, match="open for writing"):
            lr.export_lerobot(source, tmp_path / "busy", progress=False)
    finally:
        held.close()


def test_write_mp4_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    frames = _frames(rng, 6, 0)[:, 0]
    path = write_mp4(tmp_path / "v.mp4", frames, fps=20)
    back = read_mp4(path)
    assert back.shape == frames.shape and psnr(back, frames) > MIN_PSNR_DB
    slow = read_mp4(write_mp4(tmp_path / "slow.mp4", frames, fps=20 / 3))  # evaluation's 20 / video_every
    assert slow.shape == frames.shape
    with av.open(str(tmp_path / "slow.mp4")) as c:
        assert c.streams.video[0].average_rate == Fraction(20, 3)
    full = read_mp4(write_mp4(tmp_path / "444.mp4", frames, fps=20, pix_fmt="yuv444p"))
    assert psnr(full, frames) > psnr(back, frames)
    with pytest.raises(ValueError, match="even"):
        write_mp4(tmp_path / "odd.mp4", np.zeros((2, 31, 48, 3), np.uint8), fps=20)
    with pytest.raises(TypeError, match="uint8"):
        write_mp4(tmp_path / "f.mp4", np.zeros((2, 32, 48, 3), np.float32), fps=20)


def test_crop_resize_moves_the_principal_point_with_the_pixels():
    frames = np.zeros((1, 40, 60, 3), np.uint8)
    K = np.array([[50.0, 0.0, 29.5], [0.0, 50.0, 19.5], [0.0, 0.0, 1.0]])  # centred
    out, K2 = lr.crop_resize(frames, K, 20)
    assert out.shape == (1, 20, 20, 3)
    np.testing.assert_allclose(K2, [[25.0, 0.0, 9.5], [0.0, 25.0, 9.5], [0.0, 0.0, 1.0]])


def test_lerobot_reader_loads_the_export(exported):
    """LeRobot's own LeRobotDataset reads the export (skips where the lerobot package is absent)."""
    pytest.importorskip(
        "lerobot",
        reason="the lerobot package is not installed in this venv "
        "(it pins torch<2.11; bench/raw/2026-12-18-cpu-session20/e-lerobot/NOTES.md runs this check)",
    )
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/rgbs_export", root=exported)
    assert len(ds) == sum(LENGTHS) and ds.num_episodes == 3
    item = ds[8]
    assert tuple(item["observation.images.front"].shape) == (3, H, W)
    assert int(item["episode_index"]) == 1 and int(item["frame_index"]) == 1


@pytest.mark.slow
def test_node_contacts_render_as_node_saliency(source, exported, tmp_path):
    """Imported 'nodes' contacts: FK positions equal MuJoCo's site positions, and the trainer's
    window_saliency over them equals observation.node_saliency (the runtime's rendering)."""
    import mujoco

    from envs.tasks import get_task
    from rgbs_jax.observation import node_saliency, window_saliency
    from rgbs_jax.saliency.camera import mujoco_camera_params
    from rgbs_jax.saliency.config import SaliencyConfig
    from rgbs_jax.sim.model import load_model

    m = load_model(get_task("pick_place"))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    q = rng.uniform(-0.3, 0.3, size=(3, 22)).astype(np.float32)
    tactile = rng.uniform(0, 3, size=(3, 44)).astype(np.float32)
    tactile[0, :5] = -0.1  # a negative reading is clipped to 0, as in neither rendering it can be drawn
    nc = lr.node_contacts(lr.task_chain("pick_place"), q, np.maximum(tactile, 0))
    adr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in rc.JOINT_NAMES]
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in rc.TACTILE_NODE_NAMES]
    for i in range(3):
        d.qpos[adr] = q[i]
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(nc["contact_pos"][i], d.site_xpos[sites], atol=2e-5)
    cam_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in rc.CAMERA_NAMES]
    cams = mujoco_camera_params(d.cam_xpos[cam_ids], d.cam_xmat[cam_ids], m.cam_fovy[cam_ids], width=64, height=64)
    cfg = SaliencyConfig()
    ours = window_saliency(
        {k: nc[k][None] for k in ("contact_pos", "contact_mag", "contact_mask")},
        {"K": cams.K[None], "R": cams.R[None], "t": cams.t[None]},
        cfg,
        64,
    )[0]
    ref = node_saliency(lr.task_chain("pick_place"), q, np.maximum(tactile, 0), cams, cfg, 64)
    assert float(np.max(ref)) > 0.1  # nodes are in view: the comparison is not of empty maps
    np.testing.assert_allclose(np.asarray(ours), np.asarray(ref), atol=1e-6)
    assert nc["contact_mask"].all() and (nc["contact_force"] == 0).all()
    # a dataset as a real robot records it (no rgbs_jax side data: no contacts, seeds or cameras)
    real = tmp_path / "real"
    lr.shutil.copytree(exported, real)
    lr.shutil.rmtree(real / "meta/rgbs_jax")
    ep_path = real / "meta/episodes/chunk-000/file-000.parquet"
    eps = pq.read_table(ep_path)
    pq.write_table(eps.select([c for c in eps.column_names if not c.startswith(("cameras/", "rgbs_jax/"))]), ep_path)
    with pytest.raises(ValueError, match="task is required"):
        lr.import_lerobot(real, tmp_path / "nodes.zarr", progress=False)
    with pytest.raises(ValueError, match="no camera calibration"):
        lr.import_lerobot(real, tmp_path / "nodes.zarr", task="pick_place", progress=False)
    cams = {c: dict(zip("KRt", (x.tolist() for x in _camera(i)))) for i, c in enumerate(CAMS)}
    out = lr.import_lerobot(
        real, tmp_path / "nodes.zarr", task="pick_place", cameras=cams, image_size=16, progress=False
    )
    back = storage.load_dataset(out)
    assert back.schema.num_contacts == 44 and back.metadata["saliency_source"] == "nodes"
    assert back.schema.image_size == (16, 16) and back.data["rgb"].shape[2:] == (16, 16, 3)
    np.testing.assert_array_equal(back.episodes["seed"], [0, 1, 2])
    np.testing.assert_allclose(back.episodes["K"][0, 0], [[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]], atol=1e-5)
    np.testing.assert_array_equal(back.episodes["init_state"], back.data["proprio"][[0, 7, 12]])
    want = lr.node_contacts(lr.task_chain("pick_place"), back.data["proprio"], back.data["tactile"])
    for key, value in want.items():
        np.testing.assert_array_equal(back.data[key], value, err_msg=key)
    # the same slots for our own data: in memory (with_node_contacts) and on disk (nodes_dataset)
    ours = storage.load_dataset(source)
    mem = lr.with_node_contacts(ours)
    disk = storage.load_dataset(lr.nodes_dataset(source, tmp_path / "ours_nodes.zarr", progress=False))
    assert mem.schema == disk.schema and mem.schema.num_contacts == 44
    for key in storage.STEP_KEYS:
        np.testing.assert_array_equal(mem.data[key], disk.data[key], err_msg=key)
    np.testing.assert_array_equal(disk.data["rgb"], ours.data["rgb"])
    np.testing.assert_array_equal(disk.episodes["K"], ours.episodes["K"])


def test_a_replacement_killed_between_its_renames_keeps_the_old_output(source, tmp_path):
    out = lr.export_lerobot(source, tmp_path / "ds", progress=False)
    lr.os.replace(out, tmp_path / ".ds.0123.old.rgbs-tmp")  # what _move_into_place leaves if killed midway
    (tmp_path / ".ds.4567.rgbs-tmp").mkdir()  # and the new output's temp directory
    with pytest.raises(FileExistsError):  # the old output is back: no replacing it without overwrite
        lr.export_lerobot(source, out, progress=False)
    assert (out / "meta/info.json").is_file()
    lr.export_lerobot(source, out, overwrite=True, progress=False)
    assert (out / "meta/info.json").is_file() and not list(tmp_path.glob(".ds.*"))


def test_cli_refuses_to_clobber_and_overwrites_when_asked(source, exported, tmp_path, capsys):
    assert lr.main(["export", "--dataset", str(source), "--out", str(exported), "--no-progress"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    out = tmp_path / "cli.zarr"
    assert lr.main(["import", "--src", str(exported), "--out", str(out), "--no-progress"]) == 0
    assert lr.main(["import", "--src", str(exported), "--out", str(out), "--no-progress"]) == 2
    assert "exists" in capsys.readouterr().err
    assert lr.main(["import", "--src", str(exported), "--out", str(out), "--no-progress", "--overwrite"]) == 0
    assert storage.DatasetReader(out).num_frames == sum(LENGTHS)
    assert lr.main(["import", "--src", str(tmp_path / "nope"), "--out", str(tmp_path / "y.zarr")]) == 2
    assert "meta/info.json is missing" in capsys.readouterr().err
