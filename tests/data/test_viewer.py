"""`python -m rgbs_jax.data.viewer`: a dataset episode as an mp4 (decoded by PyAV), its saliency
from the dense contacts or from the FK-placed tactile nodes (`observation.node_saliency`)."""

import sys
from pathlib import Path

import av
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.data import lerobot, storage, viewer
from rgbs_jax.observation import node_saliency
from rgbs_jax.saliency.camera import CameraParams
from rgbs_jax.saliency.config import SaliencyConfig
from rgbs_jax.video import CAPTION_LINE_PX, episode_frames

# the training tests' dataset writer lives in tests/train (imported by path: CI has no 'tests' package)
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
from rgbs_train_testutil import robot_cameras, write_dataset  # noqa: E402

IMAGE = 32


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return str(
        write_dataset(
            tmp_path_factory.mktemp("viewer") / "demos.zarr",
            image_size=IMAGE,
            episodes=2,
            length=6,
            cameras=robot_cameras(IMAGE),
        )
    )


def _decode(path):
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return float(stream.average_rate), np.stack([f.to_ndarray(format="rgb24") for f in container.decode(stream)])


def test_viewer_writes_both_sources(dataset, tmp_path):
    ds = storage.load_dataset(dataset)
    e, every = 1, 2
    a, b = int(ds.episode_ends[0]), int(ds.episode_ends[1])  # episode 1: 7 frames
    cams = CameraParams(*(jnp.asarray(ds.episodes[k][e], jnp.float32) for k in ("K", "R", "t")))
    ref_nodes = np.asarray(
        node_saliency(
            lerobot.task_chain("pick_place"),
            ds.data["proprio"][a:b],
            ds.data["tactile"][a:b],
            cams,
            SaliencyConfig(),
            IMAGE,
        )
    )
    nodes = viewer.episode_saliency(
        lerobot.node_contacts(lerobot.task_chain("pick_place"), ds.data["proprio"][a:b], ds.data["tactile"][a:b]),
        {k: ds.episodes[k][e] for k in ("K", "R", "t")},
        SaliencyConfig(),
        IMAGE,
    )
    np.testing.assert_allclose(nodes, np.round(ref_nodes * 255), atol=1)
    assert nodes.max() > 200, "the nodes are in view"
    out = {}
    for src in ("contacts", "nodes"):
        path = tmp_path / f"{src}.mp4"
        assert (
            viewer.main(
                [
                    "--dataset",
                    dataset,
                    "--episodes",
                    str(e),
                    "--saliency-source",
                    src,
                    "--every",
                    str(every),
                    "--out",
                    str(path),
                ]
            )
            == 0
        )
        fps, out[src] = _decode(path)
        assert fps == 10.0 and out[src].shape == (4, 2 * CAPTION_LINE_PX + 4 + 192, 384, 3)  # 32 px x 6
    rgb = ds.data["rgb"][a:b:every]
    contacts = viewer.episode_saliency(
        {k: ds.data[k][a:b] for k in ("contact_pos", "contact_mag", "contact_mask")},
        {k: ds.episodes[k][e] for k in ("K", "R", "t")},
        SaliencyConfig(),
        IMAGE,
    )
    caps = [[[("", "text")], [("", "text")]]] * 4  # two blank lines: the band of the viewer's captions
    want = {
        "contacts": episode_frames(rgb, contacts[::every], caps),
        "nodes": episode_frames(rgb, nodes[::every], caps),
    }
    band = 2 * CAPTION_LINE_PX + 4
    where = np.abs(want["nodes"][:, band:].astype(int) - want["contacts"][:, band:].astype(int)).max(-1) > 60
    assert where.mean() > 0.02, "the two sources' overlays differ somewhere"
    for src in ("contacts", "nodes"):
        got, ref = out[src][:, band:].astype(int), want[src][:, band:].astype(int)
        other = want["nodes" if src == "contacts" else "contacts"][:, band:].astype(int)
        err, gap = np.abs(got - ref)[where].mean(), np.abs(got - other)[where].mean()
        assert err < 0.4 * gap, f"{src}: the video shows its own saliency ({err:.1f} vs {gap:.1f})"
    assert out["contacts"][:, :band].max() > 150  # the caption is written


def test_viewer_refuses_bad_input(dataset, tmp_path, capsys):
    assert viewer.main(["--dataset", dataset, "--episodes", "5", "--out", str(tmp_path / "x.mp4")]) == 2
    assert "episode must be an int in [0, 2)" in capsys.readouterr().err
    assert viewer.main(["--dataset", dataset, "--episodes", "0", "1", "--out", str(tmp_path / "x.mp4")]) == 2
    assert "pass a directory" in capsys.readouterr().err
    with pytest.raises(ValueError, match="every must be a positive int"):
        viewer.episode_video(dataset, 0, tmp_path / "y.mp4", every=0)
