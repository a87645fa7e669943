"""Dense-contact saliency vs tactile-node saliency on the same collected frames.

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session20/e-lerobot/compare_saliency.py DENSE.zarr NODES.zarr

NODES.zarr is `python -m rgbs_jax.data.lerobot nodes` (or `import --saliency nodes`) of DENSE.zarr.
Both are rendered with the trainer's window_saliency and the default SaliencyConfig.
"""
import sys
import time

import jax
import numpy as np

from rgbs_jax.data.storage import load_dataset
from rgbs_jax.observation import window_saliency
from rgbs_jax.saliency.config import SaliencyConfig

dense, nodes = load_dataset(sys.argv[1]), load_dataset(sys.argv[2])
s = dense.schema.image_size[0]
cfg = SaliencyConfig()
ep = np.searchsorted(dense.episode_ends, np.arange(dense.num_frames), side="right")


@jax.jit
def render(pos, mag, mask, K, R, t):
    return window_saliency({"contact_pos": pos[:, None], "contact_mag": mag[:, None], "contact_mask": mask[:, None]},
                           {"K": K, "R": R, "t": t}, cfg, s)[:, 0]


def maps(ds):
    out = []
    for a in range(0, ds.num_frames, 60):
        b = min(a + 60, ds.num_frames)
        e = ep[a:b]
        out.append(np.asarray(render(ds.data["contact_pos"][a:b], ds.data["contact_mag"][a:b], ds.data["contact_mask"][a:b],
                                     ds.episodes["K"][e].astype(np.float32), ds.episodes["R"][e].astype(np.float32),
                                     ds.episodes["t"][e].astype(np.float32))))
    return np.concatenate(out)  # (N, C, S, S)


t0 = time.time()
d, n = maps(dense), maps(nodes)
print(f"{dense.num_frames} frames, {dense.schema.num_cameras} cameras at {s} px, rendered in {time.time() - t0:.1f} s")
for c, cam in enumerate(dense.schema.camera_names):
    x, y = d[:, c].reshape(len(d), -1), n[:, c].reshape(len(n), -1)
    on_d, on_n = x.max(1) > 0.05, y.max(1) > 0.05
    both = on_d & on_n
    corr = [np.corrcoef(x[i], y[i])[0, 1] for i in np.nonzero(both)[0]]
    bd, bn = x > 0.05, y > 0.05
    iou = [(bd[i] & bn[i]).sum() / max((bd[i] | bn[i]).sum(), 1) for i in np.nonzero(both)[0]]
    print(f"{cam}: frames with saliency > 0.05: dense {on_d.mean():.1%}, nodes {on_n.mean():.1%}, both {both.mean():.1%}; "
          f"on frames with both: pixel correlation median {np.median(corr) if corr else float('nan'):.2f}, "
          f"IoU of the > 0.05 masks median {np.median(iou) if iou else float('nan'):.2f}; "
          f"mean saliency mass dense {x.sum(1).mean():.1f}, nodes {y.sum(1).mean():.1f}")
