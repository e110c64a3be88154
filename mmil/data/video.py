"""mp4 video frames through PyAV (``pip install 'mmil[lerobot]'``), on the CPU.

:func:`read_frames` decodes the frames at given timestamps (seconds) of a video that may hold
many episodes one after another (LeRobot v3.0 keeps an episode's start in its
``videos/<key>/from_timestamp``); :class:`Mp4Writer` encodes frames as H.264 with one
frame per ``1/fps`` s, which both of lerobot's decoders (torchcodec and pyav) read.
"""

from __future__ import annotations

from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path

import numpy as np

from mmil.data.imported import require
from mmil.errors import DatasetError, check_choice

#: How far a decoded frame's time may be from the one asked for (lerobot's ``tolerance_s``).
TOLERANCE_S = 1e-4
#: H.264 (libx264) as lerobot encodes it (``g=2``: a keyframe every second frame, cheap seeks).
CODEC = "libx264"
_OPTIONS = {"g": "2", "crf": "18", "preset": "medium"}
#: The codecs an export may write, by lerobot's name (``video.codec``): encoder and options. AV1
#: (SVT-AV1, lerobot's own default) for an export that must match a LeRobot source's videos.
CODECS: dict[str, tuple[str, dict[str, str]]] = {
    "h264": (CODEC, _OPTIONS),
    "av1": ("libsvtav1", {"g": "2", "crf": "30", "preset": "8"}),
}


def read_frames(path: str | Path, timestamps: Sequence[float]) -> np.ndarray:
    """The frames shown at ``timestamps`` (seconds into the file): uint8 ``[T, H, W, 3]`` RGB.

    Raises:
        DatasetError: the file cannot be decoded, or no frame lies within :data:`TOLERANCE_S`
            of a timestamp (the message names it and the nearest frame's time).
    """
    av = require("av", "lerobot")
    wanted = np.asarray(timestamps, dtype=np.float64)
    if wanted.size == 0:
        return np.zeros((0, 0, 0, 3), dtype=np.uint8)
    first, last = float(wanted.min()), float(wanted.max())
    times: list[float] = []
    images: list[np.ndarray] = []
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            # A backward seek lands on the keyframe at or before the first frame asked for.
            container.seek(int(first / stream.time_base), stream=stream, backward=True)
            for frame in container.decode(stream):
                if frame.time is None or frame.time < first - TOLERANCE_S:
                    continue
                if frame.time > last + TOLERANCE_S:
                    break
                times.append(float(frame.time))
                images.append(frame.to_ndarray(format="rgb24"))
    except (OSError, av.FFmpegError, IndexError) as err:
        raise DatasetError(f"cannot decode video '{path}': {err}") from err
    if not times:
        raise DatasetError(f"video '{path}' has no frame between {first:.4f} s and {last:.4f} s")
    decoded = np.asarray(times)
    nearest = np.abs(decoded[None, :] - wanted[:, None]).argmin(axis=1)
    gaps = np.abs(decoded[nearest] - wanted)
    if gaps.max() > TOLERANCE_S:
        bad = int(gaps.argmax())
        raise DatasetError(
            f"video '{path}' has no frame at {wanted[bad]:.4f} s (nearest: "
            f"{decoded[nearest[bad]]:.4f} s, tolerance {TOLERANCE_S} s)"
        )
    return np.stack([images[i] for i in nearest])


class Mp4Writer:
    """Encodes uint8 ``[T, H, W, 3]`` RGB frames into a new mp4, frame ``i`` at ``i / fps`` s.

    Frames are appended episode after episode (:meth:`add`); :attr:`info` is lerobot's
    ``features[key]["info"]`` of the video (``video.codec``, ``video.pix_fmt``...).

    Examples:
        >>> with Mp4Writer("top.mp4", fps=10, height=96, width=128) as video:  # doctest: +SKIP
        ...     video.add(frames)
    """

    def __init__(
        self, path: str | Path, *, fps: float, height: int, width: int, codec: str = "h264"
    ) -> None:
        av = require("av", "lerobot")
        check_choice("video codec", codec, CODECS)
        encoder, options = CODECS[codec]
        self._av = av
        # 4:2:0 halves the chroma planes, which needs even sides; odd ones keep full chroma.
        pix_fmt = "yuv420p" if height % 2 == 0 and width % 2 == 0 else "yuv444p"
        self._rate = Fraction(fps).limit_denominator(1001)
        self._container = av.open(str(path), "w", format="mp4")
        self._stream = self._container.add_stream(encoder, rate=self._rate, options=dict(options))
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, pix_fmt
        self._stream.codec_context.time_base = 1 / self._rate
        self.frames = 0
        rate = int(self._rate) if self._rate.denominator == 1 else float(self._rate)
        self.info: dict[str, object] = {
            "video.height": int(height), "video.width": int(width), "video.codec": codec,
            "video.pix_fmt": pix_fmt, "video.is_depth_map": False, "video.fps": rate,
            "video.channels": 3, "has_audio": False,
        }  # fmt: skip

    def add(self, frames: np.ndarray) -> None:
        """Append frames (uint8 ``[T, H, W, 3]`` of the writer's size)."""
        for image in frames:
            frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts, frame.time_base = self.frames, 1 / self._rate
            self._container.mux(self._stream.encode(frame))
            self.frames += 1

    def close(self) -> None:
        """Flush the encoder and finish the file."""
        if self._container is not None:
            self._container.mux(self._stream.encode(None))
            self._container.close()
            self._container = None

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
