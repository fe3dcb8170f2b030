"""MP4 encoding and decoding of camera frames with PyAV (the libraries LeRobot itself uses).

Encoding follows LeRobot's default ``VideoEncoderConfig`` (AV1 through libsvtav1,
yuv420p, a key frame every 2 frames so that random access stays cheap); frames carry
pts = frame number in a 1/fps time base, so a frame's time is ``pts / fps``. Decoding
looks frames up by time, as LeRobot does with ``from_timestamp + frame_index / fps``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

DEFAULT_CODEC = "libsvtav1"
DEFAULT_CRF = 30


class VideoError(ValueError):
    """A video that cannot be written or read back."""


def _av():
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole config otherwise
    try:
        import av
    except ImportError as e:  # pragma: no cover - av is a pinned dependency
        raise VideoError("reading or writing LeRobot videos needs PyAV: pip install -e '.[lerobot]'") from e
    return av


def encode_video(path: str | Path, frames, fps: int, codec: str = DEFAULT_CODEC, crf: int = DEFAULT_CRF,
                 gop: int = 2) -> dict:
    """Encode an iterable of (H, W, 3) uint8 arrays; returns LeRobot's ``video.*`` info for info.json."""
    av = _av()
    path = Path(path)
    first = True
    n = 0
    container = av.open(str(path), "w", format="mp4")
    try:
        stream = None
        for img in frames:
            img = np.ascontiguousarray(img, dtype=np.uint8)
            if first:
                h, w = img.shape[:2]
                if h % 2 or w % 2:
                    raise VideoError(f"{path.name}: frames of {h}x{w} pixels; yuv420p video needs even sizes")
                try:
                    stream = container.add_stream(codec, rate=int(fps))
                except Exception as e:
                    raise VideoError(f"video codec {codec!r} is not available in this PyAV build ({e}); "
                                     f"use libsvtav1 or libx264") from e
                stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
                opts = {"g": str(gop), "crf": str(crf)}
                if codec == "libsvtav1":
                    opts["preset"] = "12"
                stream.options = opts
                first = False
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            frame.pts = n
            n += 1
            for packet in stream.encode(frame):
                container.mux(packet)
        if stream is None:
            raise VideoError(f"{path.name}: no frames to encode")
        for packet in stream.encode():
            container.mux(packet)
    finally:
        container.close()
    return video_info(path)


def video_info(path: str | Path) -> dict:
    """The ``info`` entry LeRobot keeps per video feature (``get_video_info``'s keys)."""
    av = _av()
    with av.open(str(path), "r") as f:
        s = f.streams.video[0]
        return {
            "video.height": int(s.height), "video.width": int(s.width),
            "video.codec": s.codec_context.codec.canonical_name if hasattr(s.codec_context, "codec") else s.name,
            "video.pix_fmt": s.pix_fmt or "yuv420p", "video.is_depth_map": False,
            "video.fps": int(s.base_rate), "video.channels": 3, "has_audio": bool(f.streams.audio),
        }


def decode_frames(path: str | Path, times: np.ndarray, fps: float, size: tuple[int, int] | None = None) -> np.ndarray:
    """Frames at ``times`` (seconds, any order) as (N, H, W, 3) uint8, resized to ``size`` = (H, W).

    Each requested time takes the decoded frame nearest to it; one farther than half a frame
    period away means the video lacks that frame, which is an error (not a silent repeat)."""
    av = _av()
    path = Path(path)
    times = np.asarray(times, dtype=np.float64)
    order = np.argsort(times)
    sorted_t = times[order]
    out = None
    filled = np.zeros(len(times), dtype=bool)
    tol = 0.5 / float(fps)
    try:
        with av.open(str(path), "r") as f:
            stream = f.streams.video[0]
            stream.thread_type = "AUTO"
            for frame in f.decode(stream):
                t = float(frame.pts * frame.time_base) if frame.pts is not None else float(frame.time)
                j = int(np.searchsorted(sorted_t, t))
                hits = [k for k in (j - 1, j) if 0 <= k < len(sorted_t) and abs(sorted_t[k] - t) <= tol]
                if not hits:
                    continue
                if size is not None:
                    img = frame.to_ndarray(format="rgb24", height=int(size[0]), width=int(size[1]),
                                           interpolation="AREA")
                else:
                    img = frame.to_ndarray(format="rgb24")
                if out is None:
                    out = np.zeros((len(times),) + img.shape, dtype=np.uint8)
                k0 = hits[0]
                # every requested time equal to this one (within tolerance) takes the frame
                lo = int(np.searchsorted(sorted_t, t - tol, "left"))
                hi = int(np.searchsorted(sorted_t, t + tol, "right"))
                idx = order[lo:hi] if hi > lo else order[[k0]]
                out[idx] = img
                filled[idx] = True
    except VideoError:
        raise
    except Exception as e:  # av.error.*: truncated or not a video
        raise VideoError(f"{path}: cannot decode video ({e}); the file is corrupt or incomplete") from e
    if out is None or not filled.all():
        missing = times[~filled]
        raise VideoError(
            f"{path}: {int((~filled).sum())} of {len(times)} frames missing (first at t={missing[0]:.3f} s); "
            f"the video is shorter than meta/episodes says: the dataset is incomplete"
        )
    return out
