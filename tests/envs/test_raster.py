import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.envs import raster as R

RED = (255, 0, 0)


def painted(img, color=RED):
    return np.all(img == np.array(color, dtype=np.uint8), axis=-1)


def test_fill_rect_uses_pixel_centres():
    img = R.new_image(10, 10, (0, 0, 0))
    R.fill_rect(img, 2.0, 3.0, 5.0, 4.0, RED)  # centres 2.5, 3.5, 4.5 in x; 3.5 in y
    m = painted(img)
    assert m.sum() == 3
    assert m[3, 2:5].all()
    # corners in any order, off-image parts are clipped
    img2 = R.new_image(10, 10, (0, 0, 0))
    R.fill_rect(img2, 5.0, 4.0, 2.0, 3.0, RED)
    np.testing.assert_array_equal(img, img2)
    R.fill_rect(img2, -50, -50, 100, 100, RED)
    assert painted(img2).all()
    R.fill_rect(img2, 20, 20, 30, 30, (0, 0, 0))  # fully off-image: no-op, no error
    assert painted(img2).all()


def test_fill_circle_area_and_symmetry():
    img = R.new_image(101, 101, (0, 0, 0))
    R.fill_circle(img, 50.5, 50.5, 30.0, RED)
    m = painted(img)
    assert abs(m.sum() - np.pi * 30**2) / (np.pi * 30**2) < 0.01
    np.testing.assert_array_equal(m, m[::-1])
    np.testing.assert_array_equal(m, m[:, ::-1])
    np.testing.assert_array_equal(m, m.T)


@settings(max_examples=100, deadline=None)
@given(
    cx=st.floats(-20, 60), cy=st.floats(-20, 60), r=st.floats(0, 25),
)  # fmt: skip
def test_fill_circle_paints_exactly_the_disc(cx, cy, r):
    img = R.new_image(40, 40, (0, 0, 0))
    R.fill_circle(img, cx, cy, r, RED)
    ys, xs = np.mgrid[0:40, 0:40] + 0.5
    expect = (xs - cx) ** 2 + (ys - cy) ** 2 <= r * r
    np.testing.assert_array_equal(painted(img), expect)


def test_polygon_square_equals_rect_and_triangle_is_half():
    a = R.new_image(20, 20, (0, 0, 0))
    b = R.new_image(20, 20, (0, 0, 0))
    R.fill_polygon(a, [[3, 3], [13, 3], [13, 11], [3, 11]], RED)
    R.fill_rect(b, 3, 3, 13, 11, RED)
    assert abs(int(painted(a).sum()) - int(painted(b).sum())) <= 18  # boundary rows/cols only
    c = R.new_image(100, 100, (0, 0, 0))
    R.fill_polygon(c, [[0, 0], [100, 0], [0, 100]], RED)
    assert abs(painted(c).sum() - 5000) < 120
    # non-convex "L" shape: the notch stays empty
    d = R.new_image(20, 20, (0, 0, 0))
    R.fill_polygon(d, [[0, 0], [20, 0], [20, 10], [10, 10], [10, 20], [0, 20]], RED)
    assert painted(d)[5, 5] and painted(d)[5, 15] and painted(d)[15, 5] and not painted(d)[15, 15]
    with pytest.raises(ValueError):
        R.fill_polygon(d, [[0, 0], [1, 1]], RED)


def test_segment_thickness_and_ring():
    img = R.new_image(30, 30, (0, 0, 0))
    R.draw_segment(img, (5, 15), (25, 15), 4.0, RED)
    col = painted(img)[:, 15]
    assert col.sum() == 4
    img = R.new_image(41, 41, (0, 0, 0))
    R.draw_ring(img, 20.5, 20.5, 15, 2, RED)
    m = painted(img)
    assert not m[20, 20] and m[20, 20 + 15] and m[20, 20 - 15]


def test_digits_are_distinct_and_readable_size():
    glyphs = []
    for d in "0123456789":
        img = R.new_image(21, 15, (255, 255, 255))
        R.draw_text(img, d, 7.5, 10.5, 21, (0, 0, 0))  # 3 px per font cell
        ink = painted(img, (0, 0, 0))
        assert ink.any()
        glyphs.append(ink[1::3, 0::3].astype(int)[:7, :5])
        np.testing.assert_array_equal(glyphs[-1], R.FONT[d].astype(int))
    assert len({g.tobytes() for g in glyphs}) == 10
    with pytest.raises(ValueError):
        R.draw_text(img, "A", 5, 5, 7, (0, 0, 0))
    with pytest.raises(ValueError):
        R.draw_text(img, "1", 5, 5, 7, (0, 0, 0), anchor="middle")
    w, h = R.text_size("12", 7)
    assert (w, h) == (11.0, 7.0)


def test_world_transform_has_y_up():
    t = R.WorldTransform(0, 10, 0, 5, 100, 50)
    assert t.point(0, 5) == (0.0, 0.0)  # top-left
    assert t.point(10, 0) == (100.0, 50.0)  # bottom-right
    np.testing.assert_allclose(t.points([[5, 2.5]]), [[50, 25]])
    assert t.length(1.0) == 10.0
    img = R.new_image(50, 100, (0, 0, 0))
    R.Painter(img, t).circle(1, 4, 0.5, RED)  # near the top-left in world terms
    ys, xs = np.nonzero(painted(img))
    assert ys.mean() < 25 and xs.mean() < 50


def test_oriented_rect_rotation():
    corners = R.oriented_rect_corners(0, 0, 4, 2, np.pi / 2)
    np.testing.assert_allclose(sorted(corners[:, 0]), [-1, -1, 1, 1], atol=1e-12)
    np.testing.assert_allclose(sorted(corners[:, 1]), [-2, -2, 2, 2], atol=1e-12)
    t = R.WorldTransform(-5, 5, -5, 5, 100, 100)
    a, b = R.new_image(100, 100, (0, 0, 0)), R.new_image(100, 100, (0, 0, 0))
    R.Painter(a, t).oriented_rect(0, 0, 4, 2, 0.0, RED)
    R.Painter(b, t).rect(-2, -1, 2, 1, RED)
    assert abs(int(painted(a).sum()) - int(painted(b).sum())) <= 40


def test_nearest_resize_and_determinism():
    img = R.new_image(4, 4, (0, 0, 0))
    img[0, 0] = RED
    big = R.nearest_resize(img, 8, 8)
    assert big.shape == (8, 8, 3) and painted(big)[:2, :2].all() and painted(big).sum() == 4

    def scene():
        im = R.new_image(64, 64, (9, 9, 9))
        p = R.Painter(im, R.WorldTransform(0, 1, 0, 1, 64, 64))
        p.circle(0.3, 0.4, 0.1, RED)
        p.polyline([[0, 0], [1, 1], [1, 0]], 0.02, (0, 255, 0))
        p.text("2", 0.7, 0.7, 0.2, (0, 0, 255))
        return im

    assert scene().tobytes() == scene().tobytes()
