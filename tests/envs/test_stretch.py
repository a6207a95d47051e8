"""Stretch 2 base geometry: URDF reading and the documented fallback."""

import math
import struct
from dataclasses import replace

import pytest

from fearl.envs import stretch
from fearl.envs.stretch import FALLBACK, geometry_from_urdf, stretch_geometry, urdf_path


def test_fallback_matches_the_paper_and_urdf_numbers():
    g = FALLBACK
    assert g.track == pytest.approx(2 * 0.17035)  # wheels at y = +-0.17035 m
    assert g.wheel_radius == pytest.approx(0.0508)
    assert g.footprint_x[0] < 0 < g.footprint_x[1]  # axle inside the footprint, base sticks out behind
    assert g.footprint_x[1] - g.footprint_x[0] == pytest.approx(0.345, abs=1e-3)
    assert g.footprint_y[1] - g.footprint_y[0] == pytest.approx(0.362, abs=1e-3)
    assert g.lidar_xyz == (0.004, 0.0, 0.1664)


def test_sweep_radius_is_the_farthest_corner():
    g = FALLBACK
    corners = [math.hypot(x, y) for x in g.footprint_x for y in g.footprint_y]
    assert g.sweep_radius == max(corners)
    assert 0.33 < g.sweep_radius < 0.35


def test_footprint_center_and_half_extents():
    g = replace(FALLBACK, footprint_x=(-0.3, 0.1), footprint_y=(-0.2, 0.2))
    assert g.footprint_center == pytest.approx((-0.1, 0.0))
    assert g.footprint_half_extents == pytest.approx((0.2, 0.2))


@pytest.mark.skipif(urdf_path() is None, reason="hello-robot-stretch-urdf not installed")
def test_urdf_reading_agrees_with_fallback_bit_for_bit():
    g = geometry_from_urdf(urdf_path())
    assert g.source.startswith("urdf:")
    assert replace(g, source="fallback") == FALLBACK
    stretch_geometry.cache_clear()
    assert stretch_geometry().source.startswith("urdf:")


def test_fallback_used_when_package_missing(monkeypatch):
    monkeypatch.setattr(stretch, "urdf_path", lambda: None)
    stretch_geometry.cache_clear()
    try:
        assert stretch_geometry() is FALLBACK
    finally:
        stretch_geometry.cache_clear()


def _write_stl(path, tris):
    data = bytearray(80) + struct.pack("<I", len(tris))
    for tri in tris:
        data += struct.pack("<3f", 0, 0, 1)
        for v in tri:
            data += struct.pack("<3f", *v)
        data += struct.pack("<H", 0)
    path.write_bytes(bytes(data))


def test_geometry_from_a_small_urdf(tmp_path):
    _write_stl(tmp_path / "base.stl", [((-0.5, -0.25, 0.0), (0.25, 0.0, 0.0), (0.0, 0.25, 0.5))])
    (tmp_path / "r.urdf").write_text(
        """<robot name="t">
  <link name="base_link"><collision><geometry><mesh filename="./base.stl"/></geometry></collision></link>
  <joint name="joint_left_wheel" type="continuous"><origin xyz="0 0.2 0.06"/></joint>
  <joint name="joint_right_wheel" type="continuous"><origin xyz="0 -0.2 0.06"/></joint>
  <joint name="joint_laser" type="fixed"><origin xyz="0.01 0 0.3"/></joint>
</robot>"""
    )
    g = geometry_from_urdf(tmp_path / "r.urdf")
    assert g.track == pytest.approx(0.4)
    assert g.wheel_radius == pytest.approx(0.06)
    assert g.footprint_x == pytest.approx((-0.5, 0.25))
    assert g.footprint_y == pytest.approx((-0.25, 0.25))
    assert g.body_height == pytest.approx(0.5)
    assert g.lidar_xyz == pytest.approx((0.01, 0.0, 0.3))


def test_urdf_without_wheels_is_rejected(tmp_path):
    (tmp_path / "r.urdf").write_text('<robot name="t"><link name="base_link"/></robot>')
    with pytest.raises(ValueError, match="joint_left_wheel"):
        geometry_from_urdf(tmp_path / "r.urdf")
