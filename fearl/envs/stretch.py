"""Hello Robot Stretch 2 (RE2V0) mobile-base geometry for Indoor Navigation.

The numbers come from the ``hello-robot-stretch-urdf`` package's RE2V0 URDF
(``stretch_description_RE2V0_tool_none.urdf``) when that package is installed;
otherwise from :data:`FALLBACK`, measured from that same file (package 0.1.2).

Frame: the *base frame* is the URDF ``base_link``: origin on the floor midway
between the two drive wheels (the rotation centre of the differential drive),
``+x`` forward, ``+y`` left, ``+z`` up.  Units: metres.

What is read from the URDF:

* wheel radius = ``z`` of ``joint_left_wheel``'s origin (axle height,
  0.0508 m).  The *paper* uses ``r = 0.05`` m for the dynamics; the env uses the
  paper's value and keeps the URDF value here for reference.
* track (wheelbase ``L`` of the unicycle model) = distance between the
  ``y`` of ``joint_left_wheel`` and ``joint_right_wheel`` (0.3407 m).
* footprint = the ``x``-``y`` bounding box of ``base_link``'s collision mesh
  (``meshes/base_link_collision.STL``, a 12-triangle box):
  ``x`` in [-0.2865, 0.0585], ``y`` in [-0.1805, 0.1815]; the base sticks out
  0.2865 m *behind* the wheel axle (caster side) and 0.0585 m ahead of it.
* LiDAR mount = origin of ``joint_laser`` (``x`` 0.004, ``z`` 0.1664).
"""

from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

URDF_NAME = "RE2V0/stretch_description_RE2V0_tool_none.urdf"


@dataclass(frozen=True)
class StretchGeometry:
    """Planar geometry of the Stretch 2 mobile base (metres, base frame).

    Attributes:
        wheel_radius: drive-wheel radius (URDF axle height).
        track: lateral distance between the drive-wheel centres (``L``).
        footprint_x: ``(x_min, x_max)`` of the base's rectangular footprint.
        footprint_y: ``(y_min, y_max)`` of the footprint.
        body_height: height of the footprint box (top of the base).
        lidar_xyz: LiDAR origin in the base frame.
        source: ``"urdf:<path>"`` or ``"fallback"``.
    """

    wheel_radius: float
    track: float
    footprint_x: tuple[float, float]
    footprint_y: tuple[float, float]
    body_height: float
    lidar_xyz: tuple[float, float, float]
    source: str

    @property
    def footprint_center(self) -> tuple[float, float]:
        """Centre of the footprint rectangle in the base frame."""
        return (0.5 * sum(self.footprint_x), 0.5 * sum(self.footprint_y))

    @property
    def footprint_half_extents(self) -> tuple[float, float]:
        """Half length (x) and half width (y) of the footprint."""
        return (
            0.5 * (self.footprint_x[1] - self.footprint_x[0]),
            0.5 * (self.footprint_y[1] - self.footprint_y[0]),
        )

    @property
    def sweep_radius(self) -> float:
        """Radius of the disc swept by the footprint when turning in place.

        The farthest footprint corner from the rotation centre (origin).
        """
        return max(math.hypot(x, y) for x in self.footprint_x for y in self.footprint_y)


#: Read from ``hello-robot-stretch-urdf`` 0.1.2, RE2V0 ``tool_none`` URDF (the STL is
#: float32; these are its values widened to float64, so both sources agree bit for bit).
FALLBACK = StretchGeometry(
    wheel_radius=0.0508,
    track=0.3407,
    footprint_x=(-0.28649723529815674, 0.05849715322256088),
    footprint_y=(-0.1804971992969513, 0.18149720132350922),
    body_height=0.17099720239639282,
    lidar_xyz=(0.004, 0.0, 0.1664),
    source="fallback",
)


def _stl_bounds(path: Path) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Axis-aligned bounds of a binary STL (min corner, max corner)."""
    data = path.read_bytes()
    (n,) = struct.unpack_from("<I", data, 80)
    lo = [math.inf] * 3
    hi = [-math.inf] * 3
    for i in range(n):
        off = 84 + 50 * i + 12  # skip the facet normal
        for k in range(3):
            v = struct.unpack_from("<3f", data, off + 12 * k)
            for j in range(3):
                lo[j] = min(lo[j], v[j])
                hi[j] = max(hi[j], v[j])
    return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])


def urdf_path() -> Path | None:
    """Path of the RE2V0 URDF if ``hello-robot-stretch-urdf`` is installed, else ``None``."""
    try:
        import importlib.resources as res

        p = Path(str(res.files("stretch_urdf"))) / URDF_NAME
    except (ImportError, ModuleNotFoundError, TypeError):
        return None
    return p if p.is_file() else None


def _origin(root: ET.Element, joint: str) -> tuple[float, float, float]:
    el = root.find(f"./joint[@name='{joint}']/origin")
    if el is None:
        raise ValueError(f"joint {joint!r} has no origin")
    x, y, z = (float(t) for t in el.get("xyz", "0 0 0").split())
    return (x, y, z)


def geometry_from_urdf(path: Path) -> StretchGeometry:
    """Read wheel radius, track, footprint and LiDAR mount from a Stretch URDF.

    Raises:
        ValueError: if a needed joint or the base collision mesh is missing.
    """
    root = ET.parse(path).getroot()
    lx, ly, lz = _origin(root, "joint_left_wheel")
    rx, ry, rz = _origin(root, "joint_right_wheel")
    laser = _origin(root, "joint_laser")
    mesh_el = root.find("./link[@name='base_link']/collision/geometry/mesh")
    if mesh_el is None:
        raise ValueError("base_link has no collision mesh")
    mesh = (path.parent / mesh_el.get("filename", "")).resolve()
    (x0, y0, _), (x1, y1, z1) = _stl_bounds(mesh)
    return StretchGeometry(
        wheel_radius=0.5 * (lz + rz),
        track=abs(ly - ry),
        footprint_x=(x0, x1),
        footprint_y=(y0, y1),
        body_height=z1,
        lidar_xyz=laser,
        source=f"urdf:{path}",
    )


@lru_cache(maxsize=1)
def stretch_geometry() -> StretchGeometry:
    """The Stretch 2 geometry: from the installed URDF package, else :data:`FALLBACK`."""
    p = urdf_path()
    if p is None:
        return FALLBACK
    try:
        return geometry_from_urdf(p)
    except (OSError, ValueError, ET.ParseError, struct.error):
        return FALLBACK
