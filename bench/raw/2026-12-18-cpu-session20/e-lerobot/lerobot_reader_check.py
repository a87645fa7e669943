"""LeRobot's own reader on our export (run in a separate venv with lerobot 0.4.4; see NOTES.md).

    PYTHONPATH=/tmp/lrshim /tmp/lrvenv/bin/python lerobot_reader_check.py EXPORT_DIR REF.npz

Checks, with LeRobot's code only (LeRobotDataset, its torchcodec frame lookup by timestamp, its
compute_stats): every frame's vectors equal the reference exactly, every camera frame decodes at
its timestamp (PSNR against the reference frames), delta_timestamps windows cross no episode
boundary, and LeRobot's statistics of the reference arrays match our stats.json.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

import lerobot
from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats, get_feature_stats, sample_indices
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

root, ref = Path(sys.argv[1]), np.load(sys.argv[2])
cams = [str(c) for c in ref["camera_names"]]
ends = ref["episode_ends"]
starts = np.concatenate([[0], ends[:-1]])
n = int(ends[-1])
print(f"lerobot {lerobot.__version__}, torch {torch.__version__}")
meta = LeRobotDatasetMetadata("local/rgbs_export", root=root)
print(f"metadata: {meta.total_episodes} episodes, {meta.total_frames} frames, fps {meta.fps}, "
      f"video keys {meta.video_keys}, tasks {list(meta.tasks.index)}")
t0 = time.time()
ds = LeRobotDataset("local/rgbs_export", root=root)
print(f"LeRobotDataset: {len(ds)} frames, {ds.num_episodes} episodes, backend {ds.video_backend} "
      f"({time.time() - t0:.2f} s to open)")
assert len(ds) == n and ds.num_episodes == len(ends) and ds.fps == int(ref["fps"])
worst = {c: np.inf for c in cams}
sq = {c: 0.0 for c in cams}
t0 = time.time()
for i in range(n):
    item = ds[i]
    e = int(np.searchsorted(ends, i, side="right"))
    assert int(item["episode_index"]) == e and int(item["frame_index"]) == i - starts[e], i
    assert item["task"] == meta.tasks.index[0]
    for key, ours in (("observation.state", "proprio"), ("observation.tactile", "tactile"), ("action", "action")):
        np.testing.assert_array_equal(item[key].numpy(), ref[ours][i], err_msg=f"{key} frame {i}")
    for c, cam in enumerate(cams):
        img = item[f"observation.images.{cam}"]  # (3, H, W) float in [0, 1]
        got = np.round(img.permute(1, 2, 0).numpy() * 255.0)
        mse = float(np.mean((got - ref["rgb"][i, c].astype(np.float64)) ** 2))
        sq[cam] += mse
        worst[cam] = min(worst[cam], 10 * np.log10(255 ** 2 / max(mse, 1e-12)))
dt = time.time() - t0
for cam in cams:
    print(f"{cam}: PSNR over all {n} frames {10 * np.log10(255 ** 2 / (sq[cam] / n)):.2f} dB, "
          f"worst frame {worst[cam]:.2f} dB")
print(f"read every frame through LeRobotDataset.__getitem__: {dt:.1f} s ({n / dt:.1f} frames/s)")

# delta_timestamps: a window [-2, -1, 0] frames of the front camera, clamped at the episode start
fps = ds.fps
win = LeRobotDataset("local/rgbs_export", root=root,
                     delta_timestamps={f"observation.images.{cams[0]}": [-2 / fps, -1 / fps, 0.0],
                                       "action": [0.0, 1 / fps]})
for i in (int(starts[1]), int(starts[1]) + 1, int(starts[1]) + 5, n - 1):
    item = win[i]
    e = int(np.searchsorted(ends, i, side="right"))
    frames = np.round(item[f"observation.images.{cams[0]}"].permute(0, 2, 3, 1).numpy() * 255.0)
    for j, d in enumerate((-2, -1, 0)):
        k = max(i + d, int(starts[e]))
        mse = float(np.mean((frames[j] - ref["rgb"][k, 0]) ** 2))
        assert 10 * np.log10(255 ** 2 / max(mse, 1e-12)) > 30, (i, d, mse)
    assert bool(item[f"observation.images.{cams[0]}_is_pad"][0]) == (i - 2 < starts[e]), i
print("delta_timestamps windows: frames at the right timestamps, padding flags at episode starts")

# LeRobot's statistics of the reference arrays vs our stats.json
ours = json.loads((root / "meta/stats.json").read_text())
features = {"observation.state": {"dtype": "float32"}, "observation.tactile": {"dtype": "float32"},
            "action": {"dtype": "float32"}}
eps = [compute_episode_stats({"observation.state": ref["proprio"][a:b], "observation.tactile": ref["tactile"][a:b],
                              "action": ref["action"][a:b]}, features) for a, b in zip(starts, ends)]
for c, cam in enumerate(cams):
    for s, (a, b) in zip(eps, zip(starts, ends)):
        # float: lerobot 0.4.4 squares uint8 samples in uint8 (its bug #3682, fixed by PR #3697)
        x = np.transpose(ref["rgb"][a:b, c], (0, 3, 1, 2)).astype(np.float64)[sample_indices(b - a)]
        st = get_feature_stats(x, axis=(0, 2, 3), keepdims=True)
        s[f"observation.images.{cam}"] = {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in st.items()}
theirs = aggregate_stats(eps)
for key, st in theirs.items():
    for name, v in st.items():
        o = np.asarray(ours[key][name], np.float64)
        v = np.asarray(v, np.float64)
        assert o.shape == v.shape, (key, name, o.shape, v.shape)
        err = float(np.max(np.abs(o - v)))
        scale = float(np.max(np.asarray(theirs[key]["max"]) - np.asarray(theirs[key]["min"]))) or 1.0
        tol = 1e-5 if not name.startswith("q") else 2e-3  # LeRobot's quantiles come from 5000-bin histograms
        assert err <= tol * scale, (key, name, err, scale)
    print(f"stats {key}: min/max/mean/std/count agree to 1e-5 of the range, quantiles to "
          f"{max(float(np.max(np.abs(np.asarray(ours[key][q]) - np.asarray(theirs[key][q])))) for q in ('q01', 'q10', 'q50', 'q90', 'q99')):.2e}")
print("OK")
