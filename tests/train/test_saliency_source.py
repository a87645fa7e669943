"""`data.saliency_source`: "nodes" trains on saliency of the 44 FK-placed tactile nodes.

The same tiny dataset (the pick_place robot's real cameras, so that the nodes are in view) is
loaded with both sources; the batches share everything but the saliency, and the "nodes" maps
equal `observation.node_saliency` (the exported artifact's and the runtime's renderer) of the
window's stored joint angles and readings, which this file computes independently of the loader.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rgbs_train_testutil import robot_cameras, tiny_cfg, write_dataset

from envs.robot import constants as rc
from rgbs_jax import train as T
from rgbs_jax.config import load_config
from rgbs_jax.data import lerobot
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.observation import node_saliency
from rgbs_jax.saliency.camera import CameraParams

IMAGE = 48


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return str(
        write_dataset(tmp_path_factory.mktemp("ds") / "demos.zarr", image_size=IMAGE, cameras=robot_cameras(IMAGE))
    )


def test_saliency_source_is_validated_and_recorded(tmp_path, dataset):
    assert tiny_cfg(tmp_path, dataset).data.saliency_source == "contacts"  # the default
    cfg = tiny_cfg(tmp_path, dataset, "data.saliency_source=nodes")
    stored = cfg.to_dict()  # what train writes to <run>/config.json and into every checkpoint
    assert stored["data"]["saliency_source"] == "nodes"
    with pytest.raises(ValueError, match=r"data\.saliency_source.*'dense'"):
        load_config("cpu", None, ["data.saliency_source=dense"])


def test_nodes_batches_are_the_node_renderer(tmp_path, dataset):
    cfgs = {s: tiny_cfg(tmp_path, dataset, f"data.saliency_source={s}", name=s) for s in ("contacts", "nodes")}
    loaded = {s: T.load_data(c, dataset) for s, c in cfgs.items()}
    ds = loaded["nodes"][0]
    assert ds.schema.num_contacts == rc.NUM_TACTILE_NODES and ds.metadata["saliency_source"] == "nodes"
    assert loaded["contacts"][0].schema.num_contacts != rc.NUM_TACTILE_NODES
    # the normalizer sees proprio, tactile and actions only: the same for both sources
    assert loaded["contacts"][1].to_dict() == loaded["nodes"][1].to_dict()
    ids = jnp.arange(0, loaded["nodes"][2].window_start.shape[0], 5)
    batches, raws = {}, {}
    for s, (_, normalizer, dd) in loaded.items():
        raws[s] = gather_windows(dd, ids, normalizer)
        batches[s] = jax.jit(lambda r, c=cfgs[s]: T.batch_from_windows(r, c, jax.random.PRNGKey(0), train=False))(
            raws[s]
        )
    for key in ("rgb", "proprio", "tactile"):
        np.testing.assert_array_equal(
            np.asarray(batches["contacts"]["obs"][key]), np.asarray(batches["nodes"]["obs"][key]), err_msg=key
        )
    np.testing.assert_array_equal(np.asarray(batches["contacts"]["action"]), np.asarray(batches["nodes"]["action"]))
    sal_c, sal_n = (np.asarray(batches[s]["obs"]["saliency"]) for s in ("contacts", "nodes"))
    assert float(np.abs(sal_c - sal_n).max()) > 0.5, "the two sources must give different maps"
    # reference: node_saliency of the windows' stored joints and raw readings, centre-cropped
    cfg = cfgs["nodes"]
    h = cfg.data.policy_image_size
    o = (IMAGE - h) // 2
    ep = np.asarray(raws["nodes"]["episode"])
    frames = np.clip(
        np.asarray(loaded["nodes"][2].window_start)[np.asarray(ids)][:, None]
        + np.arange(cfg.policy_config.obs_horizon),
        ds.episode_starts[ep][:, None],
        ds.episode_ends[ep][:, None] - 1,
    )
    chain = lerobot.task_chain("pick_place")
    render = jax.jit(
        jax.vmap(lambda q, tac, K, R, t: node_saliency(chain, q, tac, CameraParams(K, R, t), cfg.saliency, IMAGE))
    )
    ref = render(
        *(jnp.asarray(ds.data[k][frames], jnp.float32) for k in ("proprio", "tactile")),
        *(jnp.asarray(ds.episodes[k][ep], jnp.float32) for k in ("K", "R", "t")),
    )
    np.testing.assert_allclose(sal_n, np.asarray(ref)[..., o : o + h, o : o + h], atol=1e-5)
    assert float(sal_n.max()) > 0.5, "the nodes must be in view of the cameras"
