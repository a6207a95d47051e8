"""11-ray LiDAR by MuJoCo ray casting, checked against analytic distances."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

mujoco = pytest.importorskip("mujoco")

from fearl.envs.indoor_world import INNER_HALF, ROBOT_BODY, IndoorLayout, Obstacle, model_xml  # noqa: E402
from fearl.envs.lidar import MAX_RANGE, RAY_ANGLES, Lidar  # noqa: E402
from fearl.envs.stretch import FALLBACK  # noqa: E402

MOUNT = FALLBACK.lidar_xyz


def _lidar(layout):
    m = mujoco.MjModel.from_xml_string(model_xml(layout, FALLBACK))
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    return Lidar(m, MOUNT, m.body(ROBOT_BODY).id, 0), d


def _wall_distance(px, py, ang):
    """Distance along direction ``ang`` from inside the square [-h, h]^2 to its boundary."""
    c, s = math.cos(ang), math.sin(ang)
    ts = []
    if abs(c) > 1e-12:
        ts.append(((INNER_HALF if c > 0 else -INNER_HALF) - px) / c)
    if abs(s) > 1e-12:
        ts.append(((INNER_HALF if s > 0 else -INNER_HALF) - py) / s)
    return min(t for t in ts if t >= 0)


@pytest.fixture(scope="module")
def empty():
    return _lidar(IndoorLayout.empty())


def test_ray_angles_left_to_right():
    assert RAY_ANGLES[0] == pytest.approx(math.pi / 2)
    assert RAY_ANGLES[5] == pytest.approx(0.0)
    assert RAY_ANGLES[-1] == pytest.approx(-math.pi / 2)
    assert np.all(np.diff(RAY_ANGLES) < 0)
    assert np.diff(RAY_ANGLES) == pytest.approx(np.full(10, -math.pi / 10))


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-2.4, 2.4),
    y=st.floats(-2.4, 2.4),
    yaw=st.floats(-math.pi, math.pi),
)
def test_empty_arena_matches_analytic_wall_distances(empty, x, y, yaw):
    lidar, d = empty
    s = lidar.scan(d, x, y, yaw)
    ox, oy, _ = lidar.origin(x, y, yaw)
    want = [min(_wall_distance(ox, oy, yaw + a), MAX_RANGE) for a in RAY_ANGLES]
    assert s == pytest.approx(want, abs=1e-9)
    assert np.all((0 <= s) & (s <= MAX_RANGE))


def test_known_pose_values(empty):
    lidar, d = empty
    # at the origin facing +x: ray 1 looks north, ray 6 east, ray 11 south
    s = lidar.scan(d, 0.0, 0.0, 0.0)
    assert s[0] == pytest.approx(INNER_HALF)
    assert s[5] == pytest.approx(INNER_HALF - MOUNT[0])
    assert s[10] == pytest.approx(INNER_HALF)
    # near the north wall facing east: the LEFT rays are short, the right ones long
    s = lidar.scan(d, 0.0, 2.5, 0.0)
    assert s[0] == pytest.approx(INNER_HALF - 2.5)
    assert s[10] == pytest.approx(MAX_RANGE)  # 5.35 m away: clipped
    assert s[0] < s[5] <= s[10]


def test_no_hit_reads_max_range(empty):
    lidar, d = empty
    s = lidar.scan(d, -2.5, 0.0, 0.0)  # ray 6 would reach the east wall at 5.346 m
    assert s[5] == MAX_RANGE
    assert lidar.hit_geoms()[5] == -1


def test_obstacles_are_seen_with_their_true_distance():
    lay = IndoorLayout(
        obstacles=(Obstacle("cylinder", 1.5, 0.0, 0.3, 0.3), Obstacle("box", 0.0, -1.0, 0.5, 0.2)),
        goals=((-2, 2), (2, 2), (0, -2.3)),
        start=(0, 0, 0),
    )
    lidar, d = _lidar(lay)
    s = lidar.scan(d, 0.0, 0.0, 0.0)
    assert s[5] == pytest.approx(1.5 - 0.3 - MOUNT[0])  # cylinder straight ahead
    assert s[10] == pytest.approx(1.0 - 0.2)  # box face to the right (south)
    assert s[0] == pytest.approx(INNER_HALF)  # nothing on the left but the wall


def test_goal_discs_and_robot_are_invisible(empty):
    lidar, d = empty
    # a goal disc lies at (0, -2) in the empty layout: a ray over it still reaches the wall
    s = lidar.scan(d, 0.0, -1.0, -math.pi / 2)
    assert s[5] == pytest.approx(INNER_HALF - 1.0 - MOUNT[0])
    # the robot's own footprint box, put right on that ray's path, is not seen either
    d.qpos[:3] = (0.0, -1.8, 0.0)
    mujoco.mj_kinematics(lidar.model, d)
    try:
        s2 = lidar.scan(d, 0.0, -1.0, -math.pi / 2)
    finally:
        d.qpos[:3] = 0.0
        mujoco.mj_kinematics(lidar.model, d)
    assert np.array_equal(s, s2)
