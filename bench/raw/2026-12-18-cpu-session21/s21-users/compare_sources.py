"""Dense-contact vs tactile-node saliency on a stored dataset: how alike are the two maps?"""
import sys, time, json
import numpy as np
from rgbs_jax.data import storage, lerobot, viewer
from rgbs_jax.saliency.config import SaliencyConfig
path = sys.argv[1]
r = storage.DatasetReader(path)
ds = r.load()
chain = lerobot.task_chain(ds.schema.task)
ends = ds.episode_ends; starts = np.concatenate([[0], ends[:-1]])
S = ds.schema.image_size[0]
stats = {"frames": 0, "touch_frames": 0}
rows = []
t0 = time.perf_counter()
for e in range(ds.num_episodes):
    a, b = int(starts[e]), int(ends[e])
    cams = {k: ds.episodes[k][e] for k in ("K", "R", "t")}
    dense = viewer.episode_saliency({k: ds.data[k][a:b] for k in ("contact_pos", "contact_mag", "contact_mask")}, cams, SaliencyConfig(), S).astype(np.float32) / 255
    nodes = viewer.episode_saliency(lerobot.node_contacts(chain, ds.data["proprio"][a:b], ds.data["tactile"][a:b]), cams, SaliencyConfig(), S).astype(np.float32) / 255
    touch = ds.data["tactile"][a:b].sum(1) > 0
    dense_any = dense.reshape(b - a, -1).max(1) > 0.05
    for t in range(b - a):
        d, n = dense[t].ravel(), nodes[t].ravel()
        rows.append((bool(touch[t]), bool(dense_any[t]), float(np.abs(d - n).mean()), float(np.corrcoef(d, n)[0, 1]) if d.std() > 0 and n.std() > 0 else np.nan,
                     float(d.sum()), float(n.sum()), float(((d > 0.5) & (n > 0.5)).sum() / max(1, ((d > 0.5) | (n > 0.5)).sum()))))
rows = np.array(rows, dtype=float)
touch, dany = rows[:, 0] > 0, rows[:, 1] > 0
sel = touch | dany
out = {"dataset": path, "episodes": int(ds.num_episodes), "frames": int(len(rows)),
       "frames_with_node_readings": int(touch.sum()), "frames_with_dense_saliency": int(dany.sum()),
       "frames_with_either": int(sel.sum()),
       "mean_abs_diff_either": float(rows[sel, 2].mean()), "pearson_r_median_either": float(np.nanmedian(rows[sel, 3])),
       "iou_above_0.5_median_either": float(np.median(rows[sel, 6])),
       "saliency_mass_ratio_nodes_over_dense_median": float(np.median(rows[sel & (rows[:, 4] > 0), 5] / rows[sel & (rows[:, 4] > 0), 4])),
       "seconds": time.perf_counter() - t0}
print(json.dumps(out, indent=1))
