"""LeRobot's own writer makes a dataset from our collected frames, for our importer to read back.

    PYTHONPATH=/tmp/lrshim /tmp/lrvenv/bin/python lerobot_writer_check.py REF.npz CAMERAS.json OUT_DIR

REF.npz from dump_reference.py. The dataset is what a LeRobot user recording this robot would
have: LeRobotDataset.create + add_frame + save_episode (AV1 by LeRobot's default encoder, PNG
frames first), no rgbs_jax side data. Then in our venv:
    python -m rgbs_jax.data.lerobot import --src OUT_DIR --out X.zarr --task pick_place --saliency nodes --cameras CAMERAS.json
"""
import sys
import time
from pathlib import Path

import numpy as np

from lerobot.datasets.lerobot_dataset import LeRobotDataset

sys.path.insert(0, str(Path(__file__).resolve().parents[4]))  # the worktree: envs.robot.constants
from envs.robot import constants as rc  # noqa: E402

ref = np.load(sys.argv[1])
out = Path(sys.argv[3])
cams = [str(c) for c in ref["camera_names"]]
h, w = ref["rgb"].shape[2:4]
features = {
    "observation.state": {"dtype": "float32", "shape": (22,), "names": list(rc.JOINT_NAMES)},
    "observation.tactile": {"dtype": "float32", "shape": (44,), "names": list(rc.TACTILE_NODE_NAMES)},
    "action": {"dtype": "float32", "shape": (22,), "names": list(rc.JOINT_NAMES)},
    **{f"observation.images.{c}": {"dtype": "video", "shape": (int(h), int(w), 3), "names": ["height", "width", "channels"]}
       for c in cams},
}
t0 = time.time()
ds = LeRobotDataset.create("local/leap_pick", fps=int(ref["fps"]), features=features, root=out,
                           robot_type="xarm6_leap", use_videos=True)
ends = ref["episode_ends"]
for a, b in zip(np.concatenate([[0], ends[:-1]]), ends):
    for i in range(a, b):
        frame = {"observation.state": ref["proprio"][i], "observation.tactile": ref["tactile"][i],
                 "action": ref["action"][i], "task": "pick up the cube and place it in the bowl"}
        for c, cam in enumerate(cams):
            frame[f"observation.images.{cam}"] = ref["rgb"][i, c]
        ds.add_frame(frame)
    ds.save_episode()
ds.finalize()
print(f"LeRobot wrote {ds.num_episodes} episodes, {ds.num_frames} frames to {out} in {time.time() - t0:.1f} s "
      f"(vcodec {ds.vcodec})")
