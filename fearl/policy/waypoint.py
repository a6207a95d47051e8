"""The planner inside the ``"indoor_waypoint"`` Module C: where to drive next, from the image.

A reactive 2x32 Module S that is told only the goal's bearing steers into obstacles that stand
between it and the goal and dithers there: a scripted controller that turns toward the *true*
goal bearing under the spec's action mask reached 67 % on Indoor (60 episodes), the same
controller pursuing the expert's path point 100 %, and 97 % with noise of 0.15 m / 8 deg on the
pose and goal.  So this Module C plans: it reads the occupancy off the top-down image
(:meth:`fearl.envs.indoor_world.OccupancyGrid.from_image`), runs the scripted expert's
cost-to-goal search (:meth:`~fearl.envs.indoor_world.OccupancyGrid.cost_to`) from its *own*
goal estimate, and walks the cost field down from its *own* position estimate.  The result is a
point about ``lookahead`` metres ahead on the planned path, which Module C hands to Module S in
the robot's frame.  Nothing here reads the simulator's state; it is ordinary, non-learned code,
and it is not verified (Module C never is: the certificate holds for every ``z``).

The ViT's pose estimate alone is too coarse for this (median 0.17 m and 7 deg, but 1 m / 100 deg
at the 99th percentile on expert trajectories), and a 0.4 m lookahead turns a 0.2 m position error
into a 30 deg bearing error.  :meth:`WaypointPlanner.refine_pose` therefore refines it the way a
mobile robot localises on a known map: among the poses near the ViT's estimate it picks the most
probable one given the measured LiDAR ``s``, ray-cast in the same occupancy grid (a coarse-to-fine
grid search).  The reversed heading is searched too: the ViT's worst errors are front/back flips
of the robot's nearly symmetric footprint.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from fearl.envs.indoor_world import ARENA_HALF, GOAL_RADIUS, OccupancyGrid, occupied_pixels
from fearl.envs.lidar import MAX_RANGE, RAY_ANGLES
from fearl.envs.stretch import stretch_geometry

#: (position step m, positions per side, yaw step rad, yaws per side) of each search stage
SEARCH = ((0.15, 3, 0.2, 4), (0.05, 2, 0.06, 2), (0.017, 1, 0.017, 1))
RANGE_SCALE = 0.05  #: m, Laplace scale of one ray's range error (the image grid is 6 cm at 96 px)
PRIOR_SIGMA = (0.2, 0.15)  #: (m, rad) spread of the ViT's position / heading error (measured: median 0.17 m, 7 deg)
RANGE_CAP = 0.5  #: m; a ray's error counts at most this much (a ray grazing an obstacle's pixel edge can hit
#: on the grid and miss in the world: one such ray must not outweigh the rest)
FLIP_COST = 2.0  #: nats for the reversed heading (the ViT's typical gross error)


@dataclass(frozen=True)
class WaypointPlanner:
    """Grid planner over the occupancy read off an Indoor top-down image.

    Attributes:
        clearance: metres the robot centre keeps from walls and obstacles (the expert's
            ``min_clearance``).
        safe_clearance: below this clearance (m) paths cost more (the expert's ``safe_clearance``).
        penalty: extra cost factor at ``clearance`` (the expert's ``penalty``).
        lookahead: metres down the cost field from the robot's cell.
        goal_quantum: the goal estimate is snapped to this grid (m) so the search is cached per
            episode instead of being redone for every jitter of the estimate.
        cache_size: occupancy grids kept (one per distinct arena seen recently).
        localize: refine the pose estimate on the image's map with the LiDAR scan (:meth:`refine_pose`).
    """

    clearance: float = 0.36
    safe_clearance: float = 0.45
    penalty: float = 20.0
    lookahead: float = 0.4
    goal_quantum: float = 0.125
    cache_size: int = 64
    localize: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "_grids", OrderedDict())  # a cache, not configuration

    def _grid(self, image: np.ndarray) -> OccupancyGrid:
        occ = occupied_pixels(image)
        key = (image.shape, hashlib.sha1(np.packbits(occ).tobytes()).hexdigest())
        grids = self._grids
        if key in grids:
            grids.move_to_end(key)
            return grids[key]
        grid = OccupancyGrid.from_occupied(occ, self.clearance)
        grids[key] = grid
        if len(grids) > self.cache_size:
            grids.popitem(last=False)
        return grid

    def plan(self, image: np.ndarray, scan: np.ndarray, goal: tuple[float, float],
             pose: tuple[float, float, float]) -> tuple[tuple[float, float], tuple[float, float, float]]:
        """The waypoint and the pose it was planned from (both world metres / rad).

        Args:
            image: ``(S, S, 3)`` uint8 top-down view.
            scan: ``(11,)`` LiDAR ranges (m).
            goal: the goal-centre estimate (m).
            pose: the robot-pose estimate ``(x, y, yaw)``, refined by :meth:`refine_pose` when
                :attr:`localize` is set.

        Returns:
            ``(waypoint (x, y), pose (x, y, yaw))``.
        """
        if self.localize:
            pose = self.refine_pose(image, scan, pose)
        return self.waypoint(image, goal, pose[:2]), tuple(float(v) for v in pose)

    def waypoint(self, image: np.ndarray, goal: tuple[float, float], position: tuple[float, float]) -> tuple[float, float]:
        """The next point to drive to (world metres).

        Args:
            image: ``(S, S, 3)`` uint8 top-down view (north up, the arena ``[-3, 3]^2`` m).
            goal: the goal-centre estimate (m).
            position: the robot-position estimate (m).

        Returns:
            ``lookahead`` metres down the planned path from ``position``; the goal estimate
            itself once the walk reaches the goal disc, or when no path is found.
        """
        grid = self._grid(np.asarray(image))
        q = self.goal_quantum
        g = (round(goal[0] / q) * q, round(goal[1] / q) * q)
        cost = grid.cost_to(g, GOAL_RADIUS, penalty=self.penalty,
                            penalty_width=self.safe_clearance - self.clearance)
        steps = max(1, int(round(self.lookahead / grid.resolution)))
        p = grid.pursuit(cost, float(position[0]), float(position[1]), steps)
        return (float(goal[0]), float(goal[1])) if p is None else p

    def refine_pose(self, image: np.ndarray, scan: np.ndarray, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        """The pose near ``pose`` whose LiDAR scan in the image's map best matches ``scan``.

        Args:
            image: ``(S, S, 3)`` uint8 top-down view (the map).
            scan: ``(11,)`` measured ranges (m), Module S's ``s``.
            pose: the prior ``(x, y, yaw)`` (m, m, rad), e.g. the ViT's estimate.

        Returns:
            The refined ``(x, y, yaw)``: a coarse-to-fine grid search (:data:`SEARCH`: +-0.45 m and
            +-0.8 rad around the prior's heading and around its reverse, then +-0.1 m and +-0.12 rad,
            then +-0.017 around the best) for the most probable pose: the ranges ray-cast in the
            occupancy grid against ``scan`` (Laplace likelihood) and a Gaussian prior around
            ``pose``.  Where the scan says little (rays at maximum range), the prior decides.
        """
        grid = self._grid(np.asarray(image))
        meas = np.minimum(np.asarray(scan, dtype=np.float64), MAX_RANGE)
        best = np.asarray(pose, dtype=np.float64)
        for stage, (dp, n_p, dy, n_y) in enumerate(SEARCH):
            off = np.arange(-n_p, n_p + 1) * dp
            yo = np.arange(-n_y, n_y + 1) * dy
            if stage == 0:  # the ViT confuses the robot's front and back: try the flipped heading too
                yo = np.concatenate([yo, yo + np.pi])
            X, Y, W = np.meshgrid(best[0] + off, best[1] + off, best[2] + yo, indexing="ij")
            cand = np.stack([X.ravel(), Y.ravel(), W.ravel()], axis=1)
            best = cand[int(np.argmin(self._neg_log_posterior(grid, cand, meas, pose)))]
        return float(best[0]), float(best[1]), float((best[2] + np.pi) % (2 * np.pi) - np.pi)


    @staticmethod
    def _neg_log_posterior(grid: OccupancyGrid, cand: np.ndarray, meas: np.ndarray, prior) -> np.ndarray:
        """``-log p(pose | scan)`` up to a constant, per candidate ``(P, 3)``: a Laplace range
        likelihood (scale :data:`RANGE_SCALE` per ray, capped at :data:`RANGE_CAP`) and a Gaussian prior around the ViT's
        estimate (:data:`PRIOR_SIGMA`), whose heading may be reversed at :data:`FLIP_COST`."""
        nll = np.minimum(np.abs(_cast(grid, cand) - meas), RANGE_CAP).sum(axis=1) / RANGE_SCALE
        d2 = (cand[:, 0] - prior[0]) ** 2 + (cand[:, 1] - prior[1]) ** 2
        dyaw = np.abs((cand[:, 2] - prior[2] + np.pi) % (2 * np.pi) - np.pi)  # in [0, pi]
        flip = dyaw > np.pi / 2
        dyaw = np.where(flip, np.pi - dyaw, dyaw)
        s_p, s_y = PRIOR_SIGMA
        return nll + 0.5 * d2 / s_p**2 + 0.5 * dyaw**2 / s_y**2 + FLIP_COST * flip


_MOUNT = stretch_geometry().lidar_xyz


def _cast(grid: OccupancyGrid, poses: np.ndarray, iters: int = 40) -> np.ndarray:
    """Ranges ``(P, 11)`` of the LiDAR at base poses ``(P, 3)`` in ``grid`` (sphere tracing on its
    clearance map: each step advances by the distance to the nearest occupied pixel, at least half a
    pixel; a ray stops inside an occupied pixel, so one that only grazes an obstacle passes it)."""
    x, y, yaw = poses[:, 0:1], poses[:, 1:2], poses[:, 2:3]
    c, s = np.cos(yaw), np.sin(yaw)
    ox = (x + c * _MOUNT[0] - s * _MOUNT[1] + ARENA_HALF).repeat(RAY_ANGLES.size, 1).ravel()
    oy = (y + s * _MOUNT[0] + c * _MOUNT[1] + ARENA_HALF).repeat(RAY_ANGLES.size, 1).ravel()
    a = (yaw + RAY_ANGLES[None, :]).ravel()
    dx, dy = np.cos(a), np.sin(a)
    t = np.zeros(a.shape)
    res, n = grid.resolution, grid.n
    flat = grid.clearance_map.ravel()
    live = np.arange(a.size)  # rays still marching
    for _ in range(iters):
        tl = t[live]
        j = np.clip(((ox[live] + tl * dx[live]) / res).astype(np.int64), 0, n - 1)
        i = np.clip(((oy[live] + tl * dy[live]) / res).astype(np.int64), 0, n - 1)
        d = flat[i * n + j]
        go = (d > 0) & (tl <= MAX_RANGE)
        live = live[go]
        if live.size == 0:
            break
        t[live] = tl[go] + np.maximum(d[go], 0.5 * res)
    return np.minimum(t, MAX_RANGE).reshape(poses.shape[0], RAY_ANGLES.size)
