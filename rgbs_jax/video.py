"""H.264 mp4 files from uint8 RGB frames (PyAV), and back; annotated episode videos.

One place for the video files the project writes: the LeRobot v3 export's camera streams
(`rgbs_jax.data.lerobot`) and the evaluation / dataset-viewer videos (`episode_frames`: the
cameras side by side, the saliency overlaid in a colour map, a caption band with the condition,
step and success; `rgbs_jax.evaluate`, `rgbs_jax.data.viewer`). Frames are (H, W, 3) uint8 RGB;
with the default yuv420p pixel format (what every player and LeRobot's decoders read; it halves the
chroma planes) H and W must be even; yuv444p keeps full-resolution colour. Frame i carries the presentation time i / fps exactly (time base
1 / fps), which LeRobot's timestamp-based frame lookup relies on.

    from rgbs_jax.video import write_mp4
    write_mp4("episode.mp4", frames, fps=20)          # frames (T, H, W, 3) uint8

    with Mp4Writer("long.mp4", fps=20) as w:          # streaming, memory-bounded
        for frame in frames:
            w.write(frame)

Defaults follow LeRobot's encoder settings where they apply to H.264: a keyframe every 2 frames
(`gop=2`, so a random frame decodes from at most one predecessor), no B-frames; `crf=18` (x264's
"visually lossless" end; LeRobot's AV1 default crf 30 is a different scale).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Iterable, Iterator
from fractions import Fraction
from pathlib import Path

import numpy as np

DEFAULT_CRF = 18
DEFAULT_GOP = 2


PIX_FMTS = ("yuv420p", "yuv444p")


def _check_frame(frame: np.ndarray, shape: tuple[int, int] | None, index: int, pix_fmt: str = "yuv420p") -> np.ndarray:
    x = np.asarray(frame)
    if x.dtype != np.uint8:
        raise TypeError(f"video frame {index}: dtype must be uint8, got {x.dtype}")
    if x.ndim != 3 or x.shape[2] != 3:
        raise ValueError(f"video frame {index}: shape must be (H, W, 3), got {x.shape}")
    h, w = x.shape[:2]
    if pix_fmt == "yuv420p" and (h % 2 or w % 2):
        raise ValueError(f"video frame {index}: height and width must be even for yuv420p, got {h}x{w}")
    if shape is not None and (h, w) != shape:
        raise ValueError(f"video frame {index}: shape {x.shape[:2]} differs from the first frame's {shape}")
    return np.ascontiguousarray(x)


class Mp4Writer:
    """Streams frames into an H.264 mp4 (context manager; `close` finishes the file).

    Args:
      path: output file (its parent must exist).
      fps: frames per second: an int (LeRobot's fps), or a positive float / Fraction for the
        evaluation videos' 20 / video_every (taken as a fraction with denominator <= 1001).
      crf: x264 constant rate factor (0 lossless luma .. 51; 18 default).
      gop: keyframe interval in frames.
      threads: encoder threads (None: x264's choice).
      pix_fmt: "yuv420p" (default: every player, LeRobot's default) or "yuv444p" (full-resolution
        colour, High 4:4:4: +6.6 dB PSNR on 64 px renders at the same size; LeRobot's decoders
        read it, browsers often do not).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        fps: int,
        *,
        crf: int = DEFAULT_CRF,
        gop: int = DEFAULT_GOP,
        threads: int | None = None,
        pix_fmt: str = "yuv420p",
    ):
        import av  # pylint: disable=import-outside-toplevel

        if (
            isinstance(fps, bool)
            or not isinstance(fps, (int, np.integer, float, Fraction))
            or not np.isfinite(float(fps))
            or fps <= 0
        ):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        if isinstance(crf, bool) or not isinstance(crf, (int, np.integer)) or not 0 <= crf <= 51:
            raise ValueError(f"crf must be an int in [0, 51], got {crf!r}")
        if isinstance(gop, bool) or not isinstance(gop, (int, np.integer)) or gop < 1:
            raise ValueError(f"gop must be a positive int, got {gop!r}")
        if pix_fmt not in PIX_FMTS:
            raise ValueError(f"pix_fmt must be one of {list(PIX_FMTS)}, got {pix_fmt!r}")
        self.pix_fmt = pix_fmt
        self.path = Path(path)
        self.fps = (
            Fraction(fps).limit_denominator(1001) if not isinstance(fps, (int, np.integer)) else Fraction(int(fps))
        )
        self._options = {"crf": str(int(crf)), "g": str(int(gop)), "bf": "0"}
        if threads is not None:
            self._options["threads"] = str(int(threads))
        self._av = av
        self._container = av.open(str(self.path), mode="w")
        self._stream = None
        self._shape: tuple[int, int] | None = None
        self.num_frames = 0
        self.bytes_muxed = 0  # encoded bytes handed to the muxer so far
        self._packets = 0

    def write(self, frame: np.ndarray) -> None:
        """Appends one (H, W, 3) uint8 RGB frame (all frames of a file share H, W)."""
        x = _check_frame(frame, self._shape, self.num_frames, self.pix_fmt)
        if self._stream is None:
            self._shape = x.shape[:2]
            s = self._container.add_stream("libx264", rate=self.fps, options=self._options)
            s.width, s.height = x.shape[1], x.shape[0]
            s.pix_fmt = self.pix_fmt
            s.time_base = 1 / self.fps
            self._stream = s
        vf = self._av.VideoFrame.from_ndarray(x, format="rgb24")
        vf.pts = self.num_frames
        vf.time_base = 1 / self.fps
        for packet in self._stream.encode(vf):
            self._mux(packet)
        self.num_frames += 1

    def _mux(self, packet) -> None:
        self.bytes_muxed += packet.size
        self._packets += 1
        self._container.mux(packet)

    def estimated_bytes(self) -> float:
        """The file's size once the frames written so far are encoded (the encoder holds back a
        look-ahead of frames): frames x the mean packet size so far, or x a 1:50 compression of
        the raw frame before the first packet."""
        if self._packets:
            return self.num_frames * self.bytes_muxed / self._packets
        h, w = self._shape or (0, 0)
        return self.num_frames * h * w * 3 / 50.0

    def write_all(self, frames: Iterable[np.ndarray]) -> None:
        for f in frames:
            self.write(f)

    def close(self) -> None:
        """Flushes the encoder and closes the file (an mp4 without frames is refused)."""
        if self._container is None:
            return
        try:
            if self._stream is None:
                raise ValueError(f"{self.path}: no frames were written")
            for packet in self._stream.encode(None):
                self._mux(packet)
        finally:
            self._container.close()
            self._container = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is None:
            self.close()
        elif self._container is not None:  # an error midway: close what there is, raise the error
            self._container.close()
            self._container = None


def write_mp4(
    path: str | os.PathLike,
    frames,
    fps: int,
    *,
    crf: int = DEFAULT_CRF,
    gop: int = DEFAULT_GOP,
    pix_fmt: str = "yuv420p",
) -> Path:
    """Writes (T, H, W, 3) uint8 RGB frames (an array or an iterable of frames) as an H.264 mp4.

    Returns the path. Float frames in [0, 1] must be converted by the caller
    (`np.round(np.clip(x, 0, 1) * 255).astype(np.uint8)`), so no silent rescaling happens here.
    """
    with Mp4Writer(path, fps, crf=crf, gop=gop, pix_fmt=pix_fmt) as w:
        w.write_all(frames)
    return Path(path)


def iter_mp4(path: str | os.PathLike) -> Iterator[tuple[int, np.ndarray]]:
    """(frame number, (H, W, 3) uint8 RGB) of every frame of the first video stream, in order.

    The frame number is round(pts * time_base * fps) with fps the stream's average rate, i.e. the
    frame's position on the file's time line (LeRobot's `timestamp * fps`).
    """
    import av  # pylint: disable=import-outside-toplevel

    with av.open(str(path)) as container:
        if not container.streams.video:
            raise ValueError(f"{path}: no video stream")
        stream = container.streams.video[0]
        rate = stream.average_rate or stream.base_rate
        if not rate:
            raise ValueError(f"{path}: the video stream has no frame rate")
        for frame in container.decode(stream):
            if frame.pts is None:
                raise ValueError(f"{path}: a decoded frame has no presentation time")
            yield int(round(float(frame.pts * frame.time_base * rate))), frame.to_ndarray(format="rgb24")


def read_mp4(path: str | os.PathLike) -> np.ndarray:
    """All frames of an mp4, (T, H, W, 3) uint8 RGB; refused if frame numbers are not 0 .. T-1."""
    numbers, frames = [], []
    for n, f in iter_mp4(path):
        numbers.append(n)
        frames.append(f)
    if numbers != list(range(len(numbers))):
        raise ValueError(f"{path}: frame numbers are not consecutive from 0 (got {numbers[:8]}...)")
    return np.stack(frames) if frames else np.zeros((0, 0, 0, 3), np.uint8)


def video_info(path: str | os.PathLike) -> dict:
    """LeRobot v3's `features[<video key>]["info"]` of an mp4 (lerobot.datasets.video_utils.get_video_info)."""
    import av  # pylint: disable=import-outside-toplevel

    with av.open(str(path)) as container:
        s = container.streams.video[0]
        info = {
            "video.height": s.height,
            "video.width": s.width,
            "video.codec": s.codec_context.codec.canonical_name
            if hasattr(s, "codec_context")
            else s.codec.canonical_name,
            "video.pix_fmt": s.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(s.base_rate),
            "video.channels": 3,
        }
        has_audio = bool(container.streams.audio)
    info["has_audio"] = has_audio
    return info


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio [dB] of two uint8 image arrays of equal shape (inf if equal)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape:
        raise ValueError(f"psnr: shapes differ, {a.shape} vs {b.shape}")
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


# --------------------------------------------------------------------------------------------
# Annotated episode videos (evaluation, dataset viewer)

SALIENCY_CMAP = "turbo"  # matplotlib colour map of the saliency overlay
SALIENCY_ALPHA = 0.65  # overlay weight at saliency 1 (the weight is alpha x saliency)
MIN_TILE_SIDE = 192  # camera tiles are enlarged (nearest, integer factor) to at least this side
CAPTION_LINE_PX = 14  # caption band: this many px per line (at the font's 11 px)
CAPTION_COLOURS = {"text": (235, 235, 235), "good": (90, 220, 110), "bad": (255, 110, 90), "dim": (160, 160, 160)}


@functools.lru_cache(maxsize=8)
def colour_map_lut(name: str = SALIENCY_CMAP) -> np.ndarray:
    """(256, 3) uint8 RGB lookup table of a matplotlib colour map (read-only, cached)."""
    import matplotlib  # pylint: disable=import-outside-toplevel

    try:
        cmap = matplotlib.colormaps[name]
    except KeyError:
        raise ValueError(f"unknown colour map {name!r} (matplotlib.colormaps)") from None
    lut = np.round(cmap(np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)
    lut.flags.writeable = False
    return lut


def overlay_saliency(
    rgb: np.ndarray, saliency: np.ndarray, *, cmap: str = SALIENCY_CMAP, alpha: float = SALIENCY_ALPHA
) -> np.ndarray:
    """RGB with the saliency drawn over it in a colour map: out = (1 - w) rgb + w cmap(s), w = alpha s.

    rgb: (..., H, W, 3) uint8; saliency: (..., H, W) uint8 (0..255, as the evaluation records it)
    or float in [0, 1]. Where the saliency is 0 the image is unchanged. Returns uint8 like rgb.
    """
    rgb = np.asarray(rgb)
    sal = np.asarray(saliency)
    if rgb.dtype != np.uint8 or rgb.shape[-1] != 3:
        raise ValueError(f"overlay_saliency: rgb must be (..., H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if sal.shape != rgb.shape[:-1]:
        raise ValueError(f"overlay_saliency: saliency must have shape {rgb.shape[:-1]}, got {sal.shape}")
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"overlay_saliency: alpha must be in [0, 1], got {alpha!r}")
    level = sal if sal.dtype == np.uint8 else np.round(np.clip(sal, 0.0, 1.0) * 255).astype(np.uint8)
    w = alpha * level.astype(np.float32)[..., None] / 255.0
    out = (1.0 - w) * rgb.astype(np.float32) + w * colour_map_lut(cmap)[level].astype(np.float32)
    return np.round(out).astype(np.uint8)


@functools.lru_cache(maxsize=1)
def _font():
    """DejaVu Sans at 11 px (shipped with matplotlib; Pillow's default font has hair-thin spaces
    at this size), else Pillow's default."""
    from PIL import ImageFont  # pylint: disable=import-outside-toplevel

    try:
        from matplotlib import font_manager  # pylint: disable=import-outside-toplevel

        return ImageFont.truetype(font_manager.findfont("DejaVu Sans", fallback_to_default=True), 11)
    except (ImportError, OSError):
        return ImageFont.load_default()


def episode_frames(
    rgb: np.ndarray,
    saliency: np.ndarray,
    captions,
    *,
    cmap: str = SALIENCY_CMAP,
    alpha: float = SALIENCY_ALPHA,
    scale: int | None = None,
) -> np.ndarray:
    """An episode's video frames: a caption band above the cameras side by side, saliency overlaid.

    Args:
      rgb: (F, C, H, W, 3) uint8; saliency: (F, C, H, W) uint8 or float in [0, 1].
      captions: one caption per frame, each a list of lines, each line a list of (text, colour)
        pieces (colour an RGB triple or a `CAPTION_COLOURS` name) written one after another.
      scale: integer enlargement of the camera tiles (nearest neighbour); None: the smallest that
        makes a tile side at least `MIN_TILE_SIDE` (so that the caption fits and small renders
        can be watched).

    Returns (F, L * CAPTION_LINE_PX + 4 + s H, C s W, 3) uint8 (L: the most lines of any caption),
    height and width even (yuv420p).
    """
    from PIL import Image, ImageDraw  # pylint: disable=import-outside-toplevel

    rgb = np.asarray(rgb)
    if rgb.ndim != 5:
        raise ValueError(f"episode_frames: rgb must be (F, C, H, W, 3), got {rgb.shape}")
    f, c, h, w = rgb.shape[:4]
    if len(captions) != f:
        raise ValueError(f"episode_frames: {len(captions)} captions for {f} frames")
    if scale is None:
        scale = max(1, -(-MIN_TILE_SIDE // min(h, w)))
    if isinstance(scale, bool) or not isinstance(scale, (int, np.integer)) or scale < 1:
        raise ValueError(f"episode_frames: scale must be a positive int, got {scale!r}")
    over = overlay_saliency(rgb, saliency, cmap=cmap, alpha=alpha)  # (F, C, H, W, 3)
    tiles = np.concatenate(list(np.moveaxis(over, 1, 0)), axis=2)  # (F, H, C W, 3)
    tiles = tiles.repeat(scale, axis=1).repeat(scale, axis=2)
    lines = max((len(cap) for cap in captions), default=0)
    band = lines * CAPTION_LINE_PX + 4 if lines else 0
    height, width = band + tiles.shape[1], tiles.shape[2]
    height, width = height + height % 2, width + width % 2
    out = np.zeros((f, height, width, 3), np.uint8)
    out[:, band : band + tiles.shape[1], : tiles.shape[2]] = tiles
    font = _font()
    for i, cap in enumerate(captions):
        if not cap:
            continue
        img = Image.fromarray(out[i, :band])
        draw = ImageDraw.Draw(img)
        for k, line in enumerate(cap):
            x = 4.0
            for text, colour in line:
                fill = tuple(CAPTION_COLOURS[colour]) if isinstance(colour, str) else tuple(int(v) for v in colour)
                draw.text((x, 2 + k * CAPTION_LINE_PX), text, fill=fill, font=font)
                x += draw.textlength(text, font=font)
        out[i, :band] = np.asarray(img)
    return out
