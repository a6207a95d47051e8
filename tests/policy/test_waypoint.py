"""The ``indoor_waypoint`` planner: occupancy off the image, LiDAR scan matching, the plan."""

import math

import numpy as np
import pytest

from fearl.envs.indoor import IndoorNavEnv
from fearl.envs.indoor_expert import IndoorExpert
from fearl.envs.indoor_world import IndoorLayout, Obstacle, OccupancyGrid
from fearl.policy.waypoint import WaypointPlanner, _cast


@pytest.fixture(scope="module")
def env():
    e = IndoorNavEnv(image_size=96)
    yield e
    e.close()


def test_occupancy_from_the_image_matches_the_layout(env):
    obs, _ = env.reset(seed=3)
    img = obs["image"]
    grid = OccupancyGrid.from_image(img, 0.36)
    true = OccupancyGrid.build(env.layout, 0.36, resolution=grid.resolution)
    # the pixel estimate of clearance is within about a pixel of the true distance to the nearest wall/obstacle
    err = np.abs(np.minimum(grid.clearance_map, 2.0) - np.minimum(true.clearance_map, 2.0))
    assert np.median(err) < grid.resolution and np.percentile(err, 99) < 2.5 * grid.resolution
    assert (grid.free != true.free).mean() < 0.05


def test_from_image_rejects_a_non_square_image():
    with pytest.raises(ValueError, match="square"):
        OccupancyGrid.from_image(np.zeros((8, 9, 3), np.uint8), 0.3)


def test_cast_reproduces_the_simulated_lidar(env):
    errs = []
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        grid = OccupancyGrid.from_image(obs["image"], 0.36)
        pred = _cast(grid, np.array([env.pose]))[0]
        errs.append(np.abs(pred - obs["safety"]))
    errs = np.concatenate(errs)
    assert np.median(errs) < 0.05 and errs.max() < 0.3


def test_scan_matching_recovers_a_perturbed_pose(env):
    planner = WaypointPlanner()
    obs, _ = env.reset(seed=11)
    x, y, yaw = env.pose
    got = planner.refine_pose(obs["image"], obs["safety"], (x + 0.3, y - 0.2, yaw + 0.4))
    assert math.hypot(got[0] - x, got[1] - y) < 0.1
    assert abs((got[2] - yaw + math.pi) % (2 * math.pi) - math.pi) < 0.1


def test_the_plan_with_the_true_pose_is_the_expert_s_target(env):
    """From exact estimates the planner points where the scripted expert's pursuit points (same
    search, same parameters; the grid is the image's, so within a cell or two)."""
    planner = WaypointPlanner(localize=False)
    ex = IndoorExpert()
    obs, _ = env.reset(seed=5)
    for _ in range(30):
        x, y, yaw = env.pose
        w, pose = planner.plan(obs["image"], obs["safety"], tuple(env.layout.goals[env.goal]), (x, y, yaw))
        tx, ty = ex.target(env)
        b_plan = math.atan2(w[1] - y, w[0] - x)
        b_exp = math.atan2(ty - y, tx - x)
        assert abs((b_plan - b_exp + math.pi) % (2 * math.pi) - math.pi) < 0.35
        assert pose == (x, y, yaw)
        obs, _, term, trunc, _ = env.step(ex.act(env))
        if term or trunc:
            break


def test_plan_goes_around_an_obstacle_in_the_way():
    lay = IndoorLayout(obstacles=(Obstacle("box", 0.0, 0.0, 0.4, 1.5),), goals=((2.0, 0.0), (-2.0, 2.2), (-2.0, -2.2)),
                       start=(-2.0, 0.0, 0.0))
    e = IndoorNavEnv(image_size=96)
    obs, _ = e.reset(options={"layout": lay, "goal": 0})
    w, _ = WaypointPlanner(localize=False).plan(obs["image"], obs["safety"], (2.0, 0.0), (-1.0, 0.0, 0.0))
    assert abs(w[1]) > 0.1  # not straight into the wall in front: the path bends round one end of it
    e.close()
