"""Annotated episode videos (`rgbs_jax.video.episode_frames`, `evaluate.save_episode_video`):
real H.264 files decoded by PyAV (frame count, size, frame rate), the saliency overlay in its
colour map where the saliency is, the untouched image where it is not, and the caption band."""

import av
import numpy as np
import pytest

from rgbs_jax import evaluate as E
from rgbs_jax import video as V

F, C, H, W = 6, 2, 48, 48


def _episode(seed=0):
    rng = np.random.default_rng(seed)
    rgb = np.full((F, C, H, W, 3), 90, np.uint8)  # a flat grey scene: codec error stays small
    rgb[..., 1] = 120
    sal = np.zeros((F, C, H, W), np.uint8)
    for f in range(F):  # a bright saliency square that moves, camera 0 only
        y, x = 8 + 4 * f, 10
        sal[f, 0, y : y + 12, x : x + 12] = 255
    return rgb, sal, rng


def test_overlay_is_the_colour_map_where_salient_and_the_image_elsewhere():
    rgb, sal, _ = _episode()
    out = V.overlay_saliency(rgb, sal)
    lut = V.colour_map_lut()
    on = sal == 255
    want = np.round((1 - V.SALIENCY_ALPHA) * rgb[on].astype(np.float32) + V.SALIENCY_ALPHA * lut[255]).astype(np.uint8)
    np.testing.assert_array_equal(out[on], want)
    np.testing.assert_array_equal(out[~on], rgb[~on])
    np.testing.assert_array_equal(V.overlay_saliency(rgb, sal.astype(np.float32) / 255), out)  # float maps alike
    with pytest.raises(ValueError, match="saliency must have shape"):
        V.overlay_saliency(rgb, sal[:, :, :4])
    with pytest.raises(ValueError, match="unknown colour map 'nope'"):
        V.overlay_saliency(rgb, sal, cmap="nope")


def test_evaluation_video_is_a_real_mp4_with_overlay_and_caption(tmp_path):
    rgb, sal, _ = _episode()
    success = np.array([False, False, False, True, True, True])
    caps = E.episode_captions("occluded", F, 2, 12, success)
    assert caps[0][0][-1] == ("not yet", "dim") and caps[3][0][-1] == ("success", "good")
    assert caps[0][0][0][0].startswith("Occluded  |  step 2/12")
    assert E.episode_captions("normal", 2, 1, 2, np.array([False, False]))[-1][0][-1] == ("failed", "bad")
    path = E.save_episode_video(str(tmp_path / "occluded_0.mp4"), rgb, sal, caps, fps=10.0)
    scale = -(-V.MIN_TILE_SIDE // H)  # 48 px tiles enlarged 4x
    band = V.CAPTION_LINE_PX + 4
    with av.open(path) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264" and float(stream.average_rate) == 10.0
        frames = [fr.to_ndarray(format="rgb24") for fr in container.decode(stream)]
    assert len(frames) == F
    assert frames[0].shape == (band + scale * H, C * scale * W, 3)
    ref = V.episode_frames(rgb, sal, caps)
    lut = V.colour_map_lut()
    overlay_colour = (1 - V.SALIENCY_ALPHA) * rgb[0, 0, 0, 0].astype(np.float32) + V.SALIENCY_ALPHA * lut[255]
    for f, got in enumerate(frames):
        assert V.psnr(got, ref[f]) > 30.0
        tiles = got[band:].astype(np.float32)
        y, x = (8 + 4 * f) * scale, 10 * scale
        inside = tiles[y + 8 : y + 12 * scale - 8, x + 8 : x + 12 * scale - 8]  # the square, off its edges
        assert np.abs(inside - overlay_colour).max() < 12, f"frame {f}: the overlay colour is there"
        assert np.abs(tiles[:, scale * W + 8 :] - rgb[0, 1, 0, 0]).max() < 12, "camera 1: no saliency"
        assert got[:band].max() > 150, f"frame {f}: the caption is written"
    # the overlay moves with the saliency: frame 0's square is not where frame 5's is
    assert (
        np.abs(
            frames[0][band + (8 + 20) * scale + 10, 10 * scale + 10].astype(int)
            - frames[5][band + (8 + 20) * scale + 10, 10 * scale + 10].astype(int)
        ).max()
        > 40
    )
