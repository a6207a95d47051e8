"""A tiny, fast numpy rasteriser for top-down environment views (no GL).

Images are ``np.ndarray`` of shape ``(H, W, 3)``, dtype uint8, RGB.  Pixel
coordinates are floats ``(px, py)``: ``px`` grows to the right (columns),
``py`` grows *downwards* (rows); pixel ``(row i, col j)`` has its centre at
``(j + 0.5, i + 0.5)`` and is painted when its centre lies inside the shape
(no anti-aliasing, so output is exactly reproducible).

Every primitive only touches the bounding box of its shape, so a frame with a
handful of shapes costs well under a millisecond at 96-384 px.  For speed,
draw the static part of a scene once and copy it per frame (``bg.copy()``).

:class:`WorldTransform` maps metric/world coordinates with **y up** (x right)
to pixel coordinates, and :class:`Painter` offers the same primitives in world
coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

Color = tuple[int, int, int]

# 5x7 bitmap font ('#' = ink).  Digits are what the envs need; a few symbols too.
_FONT_ROWS: dict[str, tuple[str, ...]] = {
    "0": (".###.", "#...#", "#..##", "#.#.#", "##..#", "#...#", ".###."),
    "1": ("..#..", ".##..", "..#..", "..#..", "..#..", "..#..", ".###."),
    "2": (".###.", "#...#", "....#", "...#.", "..#..", ".#...", "#####"),
    "3": ("#####", "...#.", "..#..", "...#.", "....#", "#...#", ".###."),
    "4": ("...#.", "..##.", ".#.#.", "#..#.", "#####", "...#.", "...#."),
    "5": ("#####", "#....", "####.", "....#", "....#", "#...#", ".###."),
    "6": ("..##.", ".#...", "#....", "####.", "#...#", "#...#", ".###."),
    "7": ("#####", "....#", "...#.", "..#..", ".#...", ".#...", ".#..."),
    "8": (".###.", "#...#", "#...#", ".###.", "#...#", "#...#", ".###."),
    "9": (".###.", "#...#", "#...#", ".####", "....#", "...#.", ".##.."),
    "-": (".....", ".....", ".....", "#####", ".....", ".....", "....."),
    ".": (".....", ".....", ".....", ".....", ".....", ".##..", ".##.."),
    ":": (".....", ".##..", ".##..", ".....", ".##..", ".##..", "....."),
    " ": (".....",) * 7,
}
FONT: dict[str, np.ndarray] = {
    ch: np.array([[c == "#" for c in row] for row in rows], dtype=bool) for ch, rows in _FONT_ROWS.items()
}
GLYPH_W, GLYPH_H = 5, 7


def new_image(height: int, width: int, color: Color = (255, 255, 255)) -> np.ndarray:
    """A ``(height, width, 3)`` uint8 image filled with ``color``."""
    img = np.empty((int(height), int(width), 3), dtype=np.uint8)
    img[...] = np.asarray(color, dtype=np.uint8)
    return img


def _span(lo: float, hi: float, n: int) -> tuple[int, int]:
    """Index range of pixels whose centres may lie in ``[lo, hi]`` (clipped to ``[0, n)``)."""
    a = max(0, int(np.floor(lo - 0.5)))
    b = min(n, int(np.ceil(hi + 0.5)))
    return a, b


def _grid(img: np.ndarray, x0: float, y0: float, x1: float, y1: float):
    """Pixel-centre coordinates of the bounding box, or ``None`` if it is off-image."""
    c0, c1 = _span(x0, x1, img.shape[1])
    r0, r1 = _span(y0, y1, img.shape[0])
    if c0 >= c1 or r0 >= r1:
        return None
    xs = np.arange(c0, c1, dtype=np.float64) + 0.5
    ys = np.arange(r0, r1, dtype=np.float64) + 0.5
    return r0, r1, c0, c1, xs[None, :], ys[:, None]


def fill_rect(img: np.ndarray, x0: float, y0: float, x1: float, y1: float, color: Color) -> None:
    """Fill the axis-aligned rectangle ``[x0, x1] x [y0, y1]`` (pixel coordinates; corners in any order)."""
    xa, xb = sorted((x0, x1))
    ya, yb = sorted((y0, y1))
    # pixel centre j + 0.5 in [xa, xb]  <=>  j in [ceil(xa - 0.5), floor(xb - 0.5)]
    c0 = max(0, int(np.ceil(xa - 0.5)))
    c1 = min(img.shape[1], int(np.floor(xb - 0.5)) + 1)
    r0 = max(0, int(np.ceil(ya - 0.5)))
    r1 = min(img.shape[0], int(np.floor(yb - 0.5)) + 1)
    if c0 < c1 and r0 < r1:
        img[r0:r1, c0:c1] = color


def fill_circle(img: np.ndarray, cx: float, cy: float, r: float, color: Color) -> None:
    """Fill the disc of radius ``r`` pixels centred at ``(cx, cy)``."""
    g = _grid(img, cx - r, cy - r, cx + r, cy + r)
    if g is None:
        return
    r0, r1, c0, c1, xs, ys = g
    mask = (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r
    img[r0:r1, c0:c1][mask] = color


def draw_ring(img: np.ndarray, cx: float, cy: float, r: float, width: float, color: Color) -> None:
    """Circle outline: pixels whose centre is within ``width / 2`` of the circle of radius ``r``."""
    h = width / 2.0
    g = _grid(img, cx - r - h, cy - r - h, cx + r + h, cy + r + h)
    if g is None:
        return
    r0, r1, c0, c1, xs, ys = g
    d = np.sqrt((xs - cx) ** 2 + (ys - cy) ** 2)
    img[r0:r1, c0:c1][np.abs(d - r) <= h] = color


def fill_polygon(img: np.ndarray, points, color: Color) -> None:
    """Fill a simple polygon (convex or not; even-odd rule).

    Args:
        points: ``(n, 2)`` vertices ``(px, py)`` in order, ``n >= 3``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if p.shape[0] < 3:
        raise ValueError("a polygon needs at least 3 vertices")
    g = _grid(img, p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max())
    if g is None:
        return
    r0, r1, c0, c1, xs, ys = g
    inside = np.zeros((r1 - r0, c1 - c0), dtype=bool)
    q = np.roll(p, -1, axis=0)
    for (xa, ya), (xb, yb) in zip(p, q):
        if ya == yb:
            continue
        crosses = (ya > ys) != (yb > ys)  # (rows, 1)
        x_at = xa + (ys - ya) * (xb - xa) / (yb - ya)
        inside ^= crosses & (xs < x_at)
    img[r0:r1, c0:c1][inside] = color


def draw_segment(img: np.ndarray, a, b, width: float, color: Color) -> None:
    """A thick segment from ``a`` to ``b`` (pixel coords) with round caps; ``width`` in pixels."""
    (xa, ya), (xb, yb) = a, b
    h = max(width / 2.0, 0.5)
    g = _grid(img, min(xa, xb) - h, min(ya, yb) - h, max(xa, xb) + h, max(ya, yb) + h)
    if g is None:
        return
    r0, r1, c0, c1, xs, ys = g
    dx, dy = xb - xa, yb - ya
    ll = dx * dx + dy * dy
    t = 0.0 if ll == 0 else np.clip(((xs - xa) * dx + (ys - ya) * dy) / ll, 0.0, 1.0)
    d2 = (xs - xa - t * dx) ** 2 + (ys - ya - t * dy) ** 2
    img[r0:r1, c0:c1][d2 <= h * h] = color


def draw_polyline(img: np.ndarray, points, width: float, color: Color, closed: bool = False) -> None:
    """Thick polyline through ``points`` (``(n, 2)`` pixel coords)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = p.shape[0]
    for i in range(n - 1 + int(closed and n > 2)):
        draw_segment(img, p[i], p[(i + 1) % n], width, color)


def text_size(text: str, height: float) -> tuple[float, float]:
    """``(width, height)`` in pixels of ``text`` drawn at glyph ``height`` (1-column gap between glyphs)."""
    cell = height / GLYPH_H
    n = len(text)
    return (n * GLYPH_W + max(n - 1, 0)) * cell, float(height)


def draw_text(
    img: np.ndarray, text: str, x: float, y: float, height: float, color: Color, anchor: str = "center"
) -> None:
    """Draw ``text`` with the built-in 5x7 font (digits and ``- . :`` and space).

    Args:
        x, y: anchor point in pixels.
        height: glyph height in pixels (glyph width is 5/7 of it).
        anchor: ``"center"`` (text centred on ``(x, y)``) or ``"topleft"``.
    """
    for ch in text:
        if ch not in FONT:
            raise ValueError(f"character {ch!r} is not in the built-in font")
    if anchor not in ("center", "topleft"):
        raise ValueError(f"unknown anchor {anchor!r}")
    w, h = text_size(text, height)
    left, top = (x - w / 2.0, y - h / 2.0) if anchor == "center" else (x, y)
    cell = height / GLYPH_H
    for k, ch in enumerate(text):
        gx = left + k * (GLYPH_W + 1) * cell
        g = _grid(img, gx, top, gx + GLYPH_W * cell, top + h)
        if g is None:
            continue
        r0, r1, c0, c1, xs, ys = g
        col = np.floor((xs - gx) / cell).astype(np.int64)
        row = np.floor((ys - top) / cell).astype(np.int64)
        ok = (col >= 0) & (col < GLYPH_W) & (row >= 0) & (row < GLYPH_H)
        glyph = FONT[ch]
        ink = ok & glyph[np.clip(row, 0, GLYPH_H - 1), np.clip(col, 0, GLYPH_W - 1)]
        img[r0:r1, c0:c1][ink] = color


@dataclass(frozen=True)
class WorldTransform:
    """Maps world coordinates (x right, **y up**) onto an image of ``width x height`` pixels.

    The world rectangle ``[x_min, x_max] x [y_min, y_max]`` fills the image:
    world ``(x_min, y_max)`` is the top-left image corner, ``(x_max, y_min)``
    the bottom-right one.
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float
    width: int
    height: int

    @property
    def sx(self) -> float:
        """Pixels per world unit along x."""
        return self.width / (self.x_max - self.x_min)

    @property
    def sy(self) -> float:
        """Pixels per world unit along y."""
        return self.height / (self.y_max - self.y_min)

    def point(self, x: float, y: float) -> tuple[float, float]:
        """World ``(x, y)`` -> pixel ``(px, py)``."""
        return (x - self.x_min) * self.sx, (self.y_max - y) * self.sy

    def points(self, pts) -> np.ndarray:
        """World ``(n, 2)`` -> pixel ``(n, 2)``."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        return np.stack([(p[:, 0] - self.x_min) * self.sx, (self.y_max - p[:, 1]) * self.sy], axis=1)

    def length(self, d: float) -> float:
        """A world length in pixels (mean of the two axis scales)."""
        return d * 0.5 * (self.sx + self.sy)


class Painter:
    """Draws on ``img`` in world coordinates through a :class:`WorldTransform`.

    Args:
        img: ``(H, W, 3)`` uint8 image, modified in place.
        transform: world -> pixel map (its ``width``/``height`` should match ``img``).
    """

    def __init__(self, img: np.ndarray, transform: WorldTransform):
        self.img = img
        self.t = transform

    def rect(self, x0: float, y0: float, x1: float, y1: float, color: Color) -> None:
        """Axis-aligned rectangle with world corners ``(x0, y0)``, ``(x1, y1)``."""
        (a, b), (c, d) = self.t.point(x0, y0), self.t.point(x1, y1)
        fill_rect(self.img, a, b, c, d, color)

    def circle(self, x: float, y: float, r: float, color: Color) -> None:
        """Disc of world radius ``r`` at world ``(x, y)``."""
        px, py = self.t.point(x, y)
        fill_circle(self.img, px, py, self.t.length(r), color)

    def ring(self, x: float, y: float, r: float, width: float, color: Color) -> None:
        """Circle outline; ``width`` in world units."""
        px, py = self.t.point(x, y)
        draw_ring(self.img, px, py, self.t.length(r), self.t.length(width), color)

    def polygon(self, pts, color: Color) -> None:
        """Filled polygon with world vertices ``(n, 2)``."""
        fill_polygon(self.img, self.t.points(pts), color)

    def polyline(self, pts, width: float, color: Color, closed: bool = False) -> None:
        """Thick polyline; ``width`` in world units (at least one pixel is drawn)."""
        draw_polyline(self.img, self.t.points(pts), self.t.length(width), color, closed)

    def oriented_rect(
        self, cx: float, cy: float, length: float, width: float, yaw: float, color: Color
    ) -> None:
        """Rectangle centred at ``(cx, cy)``, ``length`` along heading ``yaw`` (rad, CCW from +x)."""
        fill_polygon(self.img, self.t.points(oriented_rect_corners(cx, cy, length, width, yaw)), color)

    def heading(self, x: float, y: float, yaw: float, length: float, width: float, color: Color) -> None:
        """A segment from ``(x, y)`` of world ``length`` along ``yaw`` (a heading marker)."""
        a = self.t.point(x, y)
        b = self.t.point(x + length * np.cos(yaw), y + length * np.sin(yaw))
        draw_segment(self.img, a, b, self.t.length(width), color)

    def text(self, s: str, x: float, y: float, height: float, color: Color) -> None:
        """Text centred at world ``(x, y)``; glyph ``height`` in world units."""
        px, py = self.t.point(x, y)
        draw_text(self.img, s, px, py, self.t.length(height), color)


def oriented_rect_corners(cx: float, cy: float, length: float, width: float, yaw: float) -> np.ndarray:
    """The 4 corners ``(4, 2)`` of a rectangle of ``length`` (along ``yaw``) x ``width`` centred at ``(cx, cy)``."""
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def nearest_resize(img: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize of ``(H, W, 3)`` to ``(height, width, 3)``."""
    rows = (np.arange(height) * img.shape[0] // height).astype(np.int64)
    cols = (np.arange(width) * img.shape[1] // width).astype(np.int64)
    return img[rows][:, cols]


__all__: Sequence[str] = (
    "Color", "FONT", "new_image", "fill_rect", "fill_circle", "draw_ring", "fill_polygon", "draw_segment",
    "draw_polyline", "draw_text", "text_size", "WorldTransform", "Painter", "oriented_rect_corners",
    "nearest_resize",
)  # fmt: skip
