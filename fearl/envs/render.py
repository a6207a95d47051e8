"""Saving env frames and episodes as PNG / GIF (Pillow)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from fearl.errors import EnvError


def _pil():
    try:
        from PIL import Image
    except ImportError:
        raise EnvError("saving images needs Pillow: pip install 'fearl[envs]'") from None
    return Image


def save_png(frame: np.ndarray, path) -> Path:
    """Write one ``(H, W, 3)`` uint8 frame as PNG; returns the path."""
    frame = _check(frame)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _pil().fromarray(frame).save(path, format="PNG", optimize=True)
    return path


def save_gif(frames: Sequence[np.ndarray], path, fps: float = 10.0, loop: int = 0) -> Path:
    """Write frames (each ``(H, W, 3)`` uint8, same size) as an animated GIF at ``fps`` frames/s."""
    if len(frames) == 0:
        raise EnvError("no frames to save")
    Image = _pil()
    imgs = [Image.fromarray(_check(f)) for f in frames]
    if any(im.size != imgs[0].size for im in imgs):
        raise EnvError("all GIF frames must have the same size")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    duration = max(20, int(round(1000.0 / fps)))  # ms per frame (GIF resolution is 10 ms)
    imgs[0].save(path, format="GIF", save_all=True, append_images=imgs[1:], duration=duration, loop=loop,
                 optimize=False)  # fmt: skip
    return path


def save_frames(frames: Sequence[np.ndarray], path, fps: float = 10.0) -> Path:
    """``.png`` -> the last frame; ``.gif`` -> all frames animated."""
    suffix = Path(path).suffix.lower()
    if suffix == ".png":
        if len(frames) == 0:
            raise EnvError("no frames to save")
        return save_png(frames[-1], path)
    if suffix == ".gif":
        return save_gif(frames, path, fps=fps)
    raise EnvError(f"unsupported image type {suffix!r} for {path}: use .png or .gif")


def _check(frame) -> np.ndarray:
    f = np.asarray(frame)
    if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
        raise EnvError(f"a frame must be (H, W, 3) uint8, got {f.shape} {f.dtype}")
    return np.ascontiguousarray(f)
