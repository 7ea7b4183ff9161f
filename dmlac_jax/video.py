"""Videos of a policy: frames ``[H, W, 3]`` uint8 written to MP4 with imageio's ffmpeg plugin."""

from __future__ import annotations

import os
import warnings
from contextlib import contextmanager

import numpy as np


@contextmanager
def _quiet_fork():
    """imageio starts ffmpeg with subprocess (fork + exec at once), which JAX's fork warning
    does not concern."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        yield


class VideoWriter:
    """An MP4 file at ``path`` (its directory is created) taking frames one at a time."""

    def __init__(self, path: str, fps: float):
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg
        except ImportError as e:  # pragma: no cover - depends on the install
            raise ImportError("videos are written with imageio and imageio-ffmpeg, which are not installed: "
                              "pip install 'dmlac-jax[video]'") from e
        imageio_ffmpeg.get_ffmpeg_exe()  # the ffmpeg binary imageio writes MP4 with
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        self.path = path
        self.frames = 0
        # macro_block_size=2: even frame sizes as H.264 needs them, without resizing to 16s.
        with _quiet_fork():
            self._writer = imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=2,
                                              ffmpeg_log_level="error")

    def append(self, frame: np.ndarray) -> None:
        with _quiet_fork():  # the first frame starts ffmpeg
            self._writer.append_data(np.asarray(frame, np.uint8))
        self.frames += 1

    def close(self) -> None:
        self._writer.close()
