"""How far the cube moves in each camera's image per cm of cube x and y: the red cube's pixel
centroid in the first frame of every demonstration (before the hand moves), regressed on the
cube's initial x, y. Diagnostic only: python cube_pixels.py STORE"""

import sys

import numpy as np
import zarr

r = zarr.open(sys.argv[1], mode="r")
ends = r["meta/episode_ends"][:]
starts = np.concatenate([[0], ends[:-1]])
cube = r["meta/episodes/init_state"][:, :2]
rgb = np.stack([r["data/rgb"][int(s)] for s in starts]).astype(np.float32)  # (E, C, H, W, 3)
red = (rgb[..., 0] > 120) & (rgb[..., 1] < 80) & (rgb[..., 2] < 80)
E, C, H, W = red.shape
print(f"{sys.argv[1]}: {E} first frames, {C} cameras of {H} x {W}")
for c in range(C):
    n = red[:, c].sum((1, 2))
    ys, xs = np.mgrid[:H, :W]
    u = (red[:, c] * xs).sum((1, 2)) / np.maximum(n, 1)
    v = (red[:, c] * ys).sum((1, 2)) / np.maximum(n, 1)
    ok = n > 0
    A = np.c_[cube[ok] * 100, np.ones(ok.sum())]  # per cm
    cu, *_ = np.linalg.lstsq(A, u[ok], rcond=None)
    cv, *_ = np.linalg.lstsq(A, v[ok], rcond=None)
    print(
        f"camera {c}: cube visible in {ok.sum()} / {E}, {np.median(n[ok]):.0f} px (median); "
        f"image column moves {cu[0]:+.2f} px per cm of x, {cu[1]:+.2f} per cm of y; "
        f"row {cv[0]:+.2f} per cm of x, {cv[1]:+.2f} per cm of y"
    )
print(f"cube x spread (sd) {cube[:, 0].std() * 100:.2f} cm, y {cube[:, 1].std() * 100:.2f} cm")
