"""Privileged scripted expert for Indoor Navigation (reads the true state).

Plan: once per episode, a cost-to-goal field on a 5 cm grid (8-connected
Dijkstra, :meth:`fearl.envs.indoor_world.OccupancyGrid.cost_to_goal`) over the
cells where the robot centre keeps ``min_clearance`` from every wall/obstacle,
with a steep extra cost below ``safe_clearance`` (0.45 m > the 0.339 m disc the
Stretch footprint sweeps when it turns in place), so paths run where turning
is always possible.

Act: pure pursuit with the three discrete actions.  The lookahead point is
``lookahead`` cells down the cost field from the robot's cell; if the heading
error exceeds ``heading_tol`` the expert turns toward it, else it drives
forward.  ``heading_tol`` (0.25 rad) is more than half the turn step
(0.367 rad), so the error always lands inside the band after one turn (no
left-right dithering).

Safety mask (every step): an action is *allowed* only if (1) the spec does not
forbid it at the current LiDAR reading (:class:`fearl.envs.spec_monitor.SpecMonitor`
of the env's spec), (2) the exact one-step prediction (``env.predict``) does not
collide, and (3) the predicted state is *viable*: from it some sequence of at
most ``horizon`` (6) actions allowed by (1) and (2) reaches the *safe set*
(robot centre farther than the turning disc, 0.339 m + 5 mm, from every
wall/obstacle: there every ray reads > 0.2 m at any heading, so turning in
place is allowed and collision-free forever).  This is an invariant: the start
pose is in the safe set, and a state with a return path of length <= horizon
always has an action (the path's first) that passes (3), so the expert can
always keep to safe actions.  (3) matters because the paper's Indoor spec
forbids *every* action where obstacles are within 0.2 m on rays 1-3 and 9-11,
or on rays 4-5 and 7-8, and because near a wall it
may allow only the turn that swings the base's corner into it.  The
preferred action is taken if allowed, else the first allowed of (turn toward
the target, the other turn, forward).  If nothing passes, the expert falls back
to a spec-allowed, non-colliding action, and if the spec allows nothing it
counts the event in :attr:`IndoorExpert.stats` ("no_allowed_action") and turns
toward the target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fearl.envs.indoor_world import OccupancyGrid

TURN_LEFT, TURN_RIGHT, FORWARD = 0, 1, 2


@dataclass
class IndoorExpert:
    """Scripted controller for :class:`fearl.envs.indoor.IndoorNavEnv` (privileged).

    Attributes:
        min_clearance: grid cells closer than this (m) to an obstacle are blocked.
        safe_clearance: below this clearance (m) paths cost ``1 + penalty`` times more.
        penalty: extra cost factor at ``min_clearance`` (falls linearly to 0 at ``safe_clearance``).
        lookahead: pursuit distance along the path, in grid cells (5 cm each).
        heading_tol: heading error (rad) below which the expert drives forward.
        horizon: most steps the viability look-ahead of the safety mask may take to
            get back into the safe set.
        resolution: planning grid cell side (m).
        stats: counters since construction: ``"steps"``, ``"masked"`` (the
            preferred action was not allowed), ``"fallback"`` (no action passed
            the full mask), ``"no_allowed_action"`` (the spec forbade all three).
    """

    min_clearance: float = 0.36
    safe_clearance: float = 0.45
    penalty: float = 20.0
    lookahead: int = 8
    heading_tol: float = 0.25
    horizon: int = 6
    resolution: float = 0.05
    stats: dict = field(default_factory=lambda: {"steps": 0, "masked": 0, "fallback": 0, "no_allowed_action": 0})
    _episode: tuple = field(default=(None, -1), repr=False)
    _grid: OccupancyGrid | None = field(default=None, repr=False)
    _cost: np.ndarray | None = field(default=None, repr=False)
    _dead: dict = field(default_factory=dict, repr=False)  # (pose, last) -> depth known not to reach safety

    def _plan(self, env) -> None:
        key = (id(env), env.episode_id)
        if self._episode == key:
            return
        self._grid = OccupancyGrid.build(env.layout, self.min_clearance, self.resolution)
        self._cost = self._grid.cost_to_goal(
            env.layout, env.goal, penalty=self.penalty, penalty_width=self.safe_clearance - self.min_clearance
        )
        self._episode = key
        self._dead = {}

    def target(self, env) -> tuple[float, float]:
        """The pursuit point (world m) for the env's current pose."""
        self._plan(env)
        x, y, _ = env.pose
        p = self._grid.pursuit(self._cost, x, y, self.lookahead)
        if p is None:  # inside the goal's target cells (or nothing planned): aim at the goal centre
            return tuple(float(v) for v in env.layout.goals[env.goal])
        return p

    def preferred(self, env) -> tuple[int, float]:
        """Pure-pursuit action and the heading error (rad, + = target to the left)."""
        tx, ty = self.target(env)
        x, y, yaw = env.pose
        err = (math.atan2(ty - y, tx - x) - yaw + math.pi) % (2 * math.pi) - math.pi
        if abs(err) > self.heading_tol:
            return (TURN_LEFT if err > 0 else TURN_RIGHT), err
        return FORWARD, err

    def _safe_now(self, env, s) -> list[int]:
        forb = env.monitor.forbidden(s)
        return [a for a in range(3) if a not in forb]

    def _safe_set(self, env, pose) -> bool:
        """Centre clearance above the turning disc: spinning in place here never collides nor
        activates a property (every ray then reads > 0.2 m), forever."""
        return bool(env.layout.clearance(pose[0], pose[1]) >= env.geometry.sweep_radius + 0.005)

    def _viable(self, env, pose, s, depth: int, last: int = -1) -> bool:
        """Some spec-allowed, collision-free action sequence of at most ``depth`` steps
        leads from ``(pose, s)`` into the safe set (depth-first).

        A turn right after the opposite turn is skipped (the pair cancels, so a
        shorter sequence exists), and failures are memoised per pose.
        """
        if self._safe_set(env, pose):
            return True
        if depth == 0:
            return False
        key = (round(pose[0], 9), round(pose[1], 9), round(pose[2], 9), last)  # result depends on `last`
        if self._dead.get(key, -1) >= depth:
            return False
        for b in self._safe_now(env, s):
            if {b, last} == {TURN_LEFT, TURN_RIGHT}:
                continue
            p1, col, s1 = env.predict(b, pose)
            if not col and self._viable(env, p1, s1, depth - 1, b):
                return True
        self._dead[key] = depth
        return False

    def _ok(self, env, a: int) -> bool:
        pose, col, s1 = env.predict(a)
        return (not col) and self._viable(env, pose, s1, self.horizon, a)

    def act(self, env) -> int:
        """The expert's action for the env's current state (0 TurnLeft, 1 TurnRight, 2 Forward).

        ``env`` is an :class:`~fearl.envs.indoor.IndoorNavEnv`, possibly wrapped.
        """
        env = getattr(env, "unwrapped", env)
        self.stats["steps"] += 1
        self._plan(env)
        pref, err = self.preferred(env)
        spec_ok = self._safe_now(env, env.safety)
        if not spec_ok:
            self.stats["no_allowed_action"] += 1
            return TURN_LEFT if err > 0 else TURN_RIGHT
        if pref in spec_ok and self._ok(env, pref):
            return pref
        self.stats["masked"] += 1
        toward = TURN_LEFT if err > 0 else TURN_RIGHT
        order = [toward, TURN_RIGHT if toward == TURN_LEFT else TURN_LEFT, FORWARD]
        for a in order:
            if a != pref and a in spec_ok and self._ok(env, a):
                return a
        self.stats["fallback"] += 1
        for a in order:
            if a in spec_ok and not env.predict(a)[1]:
                return a
        return next(a for a in order if a in spec_ok)
