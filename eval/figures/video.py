"""Videos of an episode, rendered from its trace alone (no simulation): ``hmrcs render TRACE
--video FILE`` and ``hmrcs eval ... --video FILE``.

Each frame is :class:`hmrcs_marl.envs.rendering.Renderer`'s picture of one trace row (mode
colours with a legend, d_safe circles, desired points, trails, a status line per robot with
its mode, the operator's state and the DDM's evidence bar, the time). Encoding uses imageio
(the ``[video]`` extra): MP4 (H.264) through its ffmpeg plugin (imageio-ffmpeg ships the
ffmpeg binary), GIF through its pillow plugin (no ffmpeg needed).

Timing (:func:`video_rows`): the video plays at real time by default — the trace's rows at
the sampling frequency F (20 frames per second for the paper scenarios). ``speed = X > 1``
keeps every X-th row (rounded) at F frames per second; ``speed < 1`` keeps every row and
plays at F · X frames per second. The last row is always the last frame.

The file is checked before any frame is drawn (:func:`hmrcs_marl.fileio.check_output`: an
existing one only with ``force``, never the trace itself) and written atomically: the
encoder writes a temporary file, which then replaces the output in one step. A GIF keeps
its frames (palette images, about 0.5 MB each) in memory until it is written: for a whole
2000-step episode prefer MP4, or a ``speed`` of a few.
"""

from __future__ import annotations

import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from hmrcs_marl.envs.rendering import Renderer
from hmrcs_marl.extras import require_extra
from hmrcs_marl.fileio import atomic_write, check_output

__all__ = ["VIDEO_FORMATS", "VIDEO_FPS_RANGE", "video_rows", "video_fps", "check_video_path",
           "write_video"]

#: File suffix → the modules its encoder needs (``[video]`` extra).
VIDEO_FORMATS = {".mp4": ("imageio", "imageio_ffmpeg"), ".gif": ("imageio",)}

#: The frame rates (frames per second) a video is written at: outside them the encoders fail
#: (a GIF frame lasts at most 655.35 s, MP4's muxer refuses rates far below one frame a
#: second) or the frames are too brief to see.
VIDEO_FPS_RANGE = (0.1, 1000.0)


def _check_speed(speed: Any) -> float:
    if (isinstance(speed, bool) or not isinstance(speed, (int, float))
            or not math.isfinite(speed) or speed <= 0):
        raise ValueError(f"--speed: expected a positive number (1 = real time, 4 = four "
                         f"times faster), got {speed!r}")
    return float(speed)


def video_rows(num_rows: int, speed: float = 1.0) -> np.ndarray:
    """The trace rows that become frames, in order (see the module docstring)."""
    speed = _check_speed(speed)
    if num_rows < 1:
        raise ValueError("the trace has no rows to render")
    step = max(speed, 1.0)
    rows = np.unique(np.round(np.arange(0.0, num_rows - 1 + 1e-9, step)).astype(np.int64))
    if rows[-1] != num_rows - 1:
        rows = np.append(rows, num_rows - 1)
    return rows


def video_fps(dt: float, speed: float = 1.0) -> float:
    """Frames per second: the sampling frequency 1/dt, times ``speed`` when it is below 1.

    Raises:
        ValueError: a bad speed, or a rate outside :data:`VIDEO_FPS_RANGE`.
    """
    fps = (1.0 / dt) * min(_check_speed(speed), 1.0)
    lo, hi = VIDEO_FPS_RANGE
    if not lo <= fps <= hi:
        hint = ("a --speed below 1 slows it" if fps > hi else
                "a --speed of at least 1 keeps the sampling frequency" if speed < 1 else
                "no speed makes a video of so slow a sampling")
        raise ValueError(f"video: {fps:g} frames per second (dt = {dt:g} s, speed "
                         f"{speed:g}), expected {lo:g} to {hi:g}: {hint}")
    return fps


def check_video_path(path: str | Path, *, force: bool = False,
                     protect: tuple = ()) -> Path:
    """Check a video output before any work: its suffix (``.mp4`` or ``.gif``), the
    ``[video]`` extra, and the file rules (:func:`~hmrcs_marl.fileio.check_output`)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in VIDEO_FORMATS:
        raise ValueError(f"--video: {p}: expected a .mp4 or .gif file, got "
                         f"{p.suffix or 'no suffix'!r}")
    require_extra(f"--video {suffix[1:].upper()}", "video", VIDEO_FORMATS[suffix])
    return check_output(p, force=force, protect=protect, what="video")


def write_video(trace: Any, path: str | Path, *, speed: float = 1.0, force: bool = False,
                protect: tuple = (), progress: bool = True) -> int:
    """Render ``trace`` (a :class:`~hmrcs_marl.envs.trace.Trace`) to ``path`` (``.mp4`` or
    ``.gif``); returns the number of frames. ``progress``: a tqdm bar on stderr.

    Raises:
        ValueError: a bad suffix or speed; OutputError: the file must not be written;
        MissingExtraError: imageio (or imageio-ffmpeg for MP4) is not installed.
    """
    p = check_video_path(path, force=force, protect=protect)
    rows = video_rows(trace.num_steps + 1, speed)
    fps = video_fps(trace.dt, speed)
    import imageio.v2 as imageio  # lazy: imageio is the [video] extra

    renderer = Renderer(trace, "rgb_array")
    with tempfile.TemporaryDirectory(prefix="hmrcs-video-") as tmp:
        out = Path(tmp) / f"video{p.suffix.lower()}"
        if p.suffix.lower() == ".mp4":
            writer = imageio.get_writer(out, format="FFMPEG", mode="I", fps=fps,
                                        codec="libx264", pixelformat="yuv420p", quality=7,
                                        macro_block_size=16, ffmpeg_log_level="error")
            frame_args: dict[str, Any] = {}
        else:  # GIF: pillow, each frame quantized to a 256-colour palette
            import imageio.v3 as iio  # lazy: imageio is the [video] extra

            writer = iio.imopen(out, "w", plugin="pillow", extension=".gif")
            frame_args = {"duration": 1000.0 / fps, "loop": 0, "bits": 8}
        bar = tqdm(total=len(rows), desc=f"video {p.name}", unit="frame", file=sys.stderr,
                   disable=not progress)
        try:
            for k in rows:
                frame = renderer.draw(trace, int(k))
                if frame_args:
                    writer.write(frame, **frame_args)
                else:
                    writer.append_data(frame)
                bar.update(1)
        finally:
            bar.close()
            writer.close()
            renderer.close()
        atomic_write(p, out.read_bytes())
    return len(rows)
