"""Privileged expert controllers for Playground and Outdoor Navigation.

Experts read the env's true state (``env.privileged_state()``), are
deterministic, and never return an action that the env's safety spec forbids
at the current safety vector (checked against ``env.monitor``, the env's
:class:`~fearl.envs.spec_monitor.SpecMonitor`).  They are teachers for
imitation (DAgger) and the policies behind ``fearl envs show``.

Indoor Navigation's expert lives in :mod:`fearl.envs.indoor_expert`.
"""

from __future__ import annotations

import math

import numpy as np

from fearl.errors import EnvError


def _unwrap(env):
    return getattr(env, "unwrapped", env)


class PlaygroundExpert:
    """Shortest safe path on the 10 px motion lattice (breadth-first search from the goal).

    The lattice is the set of positions reachable from the episode's start in
    10 px moves.  A move is allowed when the spec does not forbid it at the
    current ``s``, the centre stays in the arena and the agent disc hits no
    obstacle.  The distance-to-goal field is computed once per layout (a few
    ms) and the expert greedily descends it, so it reaches the goal whenever
    the goal is reachable under those rules.  If it is not, the expert takes
    the first allowed, non-colliding action (it never picks a forbidden one).

    With ``clearance > 0`` the path keeps that many extra pixels from every
    obstacle where it can: the potential is the distance on the lattice with
    obstacles inflated by ``clearance`` where that reaches the goal, else a
    large constant plus the plain distance (narrow corridors stay usable).
    It still descends strictly at every step, so it still reaches the goal.

    Args:
        clearance: extra margin to obstacles in px (0 = the plain shortest path).
    """

    def __init__(self, clearance: int = 0):
        if clearance < 0:
            raise EnvError(f"clearance must be >= 0 px, got {clearance}")
        self.clearance = int(clearance)
        self._key = None
        self._dist = None
        self._last = (None, None)  # (state, action set): act() and action_set() on one state plan once

    def act(self, env) -> int:
        """The expert action for the env's current state (an ``int`` in 0..3): the first of
        :meth:`action_set` (ties go to the lowest action index)."""
        return int(np.flatnonzero(self.action_set(env))[0])

    def action_set(self, env) -> np.ndarray:
        """Every action that is as good as the expert's own, shape ``(4,)`` bool.

        The allowed, non-colliding actions that reach the lowest potential; in open
        space there are usually two (the lattice distance has ties).  A learner
        trained on the whole set is not penalised for the expert's arbitrary
        tie-break.  Always contains :meth:`act`'s action.
        """
        e = _unwrap(env)
        st = e.privileged_state()
        state = (id(e), int(st["pos"][0]), int(st["pos"][1]), st["goal"], st["goals"].tobytes(),
                 st["obstacles"].tobytes())
        if self._last[0] == state:
            return self._last[1].copy()
        ok, d_of, _ = self.move_values(st, e.safety_spec, e.monitor, layout_key=id(e))
        if ok.any():
            best = ok & (d_of == d_of[ok].min())
        else:  # boxed in: any action the spec allows (the episode ends anyway)
            forbidden = e.monitor.forbidden(self._s(st))
            best = np.array([a not in forbidden for a in range(4)])
            if not best.any():
                raise EnvError(f"the playground spec forbids every action at s = {self._s(st).tolist()}")
        self._last = (state, best)
        return best.copy()

    @staticmethod
    def _s(st: dict) -> np.ndarray:
        from fearl.envs import playground as pg

        return np.array([int(st["pos"][0]) / pg.ARENA, int(st["pos"][1]) / pg.ARENA])

    def move_values(self, st: dict, spec, monitor, *, layout_key=None) -> tuple[np.ndarray, np.ndarray, float]:
        """The lattice potential around a (possibly estimated) state.

        Args:
            st: ``pos`` (2,) integer px, ``goals`` (k, 2) px, ``goal`` (index into ``goals``),
                ``obstacles`` (n, 4) ``(x0, y0, x1, y1)`` px: :meth:`PlaygroundEnv.privileged_state`'s
                layout, or a Module C's own estimate of it (:mod:`fearl.policy.playground_plan`);
                optional ``reach``: the centre distance (px) at which the goal counts as reached
                (default the env's 90 px).
            spec: the safety spec whose forbidden moves the path never takes.
            monitor: a :class:`~fearl.envs.spec_monitor.SpecMonitor` of ``spec``.
            layout_key: part of the cache key (the env's identity; ``None`` for estimates).

        Returns:
            ``(ok (4,) bool, potential after each move (4,), potential here)``: ``ok[a]`` when
            move ``a`` is allowed by the spec, stays in the arena and hits no obstacle; the
            potential is ``inf`` where ``ok`` is false or the goal is unreachable.  The field is
            planned once per layout (a few ms) and cached.
        """
        from fearl.envs import playground as pg

        key = (layout_key, st["goal"], st.get("reach"), np.asarray(st["goals"]).tobytes(), np.asarray(st["obstacles"]).tobytes(),
               int(st["pos"][0]) % pg.STEP, int(st["pos"][1]) % pg.STEP)  # fmt: skip
        if key != self._key:
            self._plan(spec, st)
            self._key = key
        x, y = int(st["pos"][0]), int(st["pos"][1])
        forbidden = monitor.forbidden(self._s(st))
        d_of = np.full(4, math.inf)
        ok = np.zeros(4, dtype=bool)
        for a in range(4):
            nx, ny = x + int(pg.MOVES[a][0]), y + int(pg.MOVES[a][1])
            if a in forbidden or not (0 <= nx <= pg.ARENA and 0 <= ny <= pg.ARENA):
                continue
            if any(pg.disc_hits_rect(nx, ny, pg.AGENT_RADIUS, o) for o in st["obstacles"]):
                continue
            ok[a], d_of[a] = True, self._lookup(nx, ny)
        return ok, d_of, self._lookup(x, y)

    def _lookup(self, x: int, y: int) -> float:
        i, j = (x - self._ox) // 10, (y - self._oy) // 10
        return float(self._dist[i, j])

    def _plan(self, spec, st) -> None:
        from fearl.envs import playground as pg

        step = pg.STEP
        ox, oy = int(st["pos"][0]) % step, int(st["pos"][1]) % step
        xs = np.arange(ox, pg.ARENA + 1, step)
        ys = np.arange(oy, pg.ARENA + 1, step)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        gx, gy = st["goals"][st["goal"]]
        reach = float(st.get("reach", pg.AGENT_RADIUS + pg.GOAL_RADIUS))  # centre distance that counts as arrived
        near_goal = (X - gx) ** 2 + (Y - gy) ** 2 <= reach**2
        # forbidden[a]: the spec forbids action a at the node (same boxes as SpecMonitor.active, vectorised)
        S = np.stack([X / pg.ARENA, Y / pg.ARENA], axis=-1)
        forbidden = np.zeros((4,) + X.shape, dtype=bool)
        for prop in spec.properties:
            acts = prop.unsafe.forbidden_actions
            if acts is None:
                continue
            inside = np.zeros(X.shape, dtype=bool)
            for b in prop.sensor_boxes:
                inside |= np.all((S >= b.lo) & (S <= b.hi), axis=-1)
            for a in acts:
                forbidden[a] |= inside
        dist = self._field(X, Y, st["obstacles"], pg.AGENT_RADIUS, near_goal, forbidden)
        if self.clearance > 0:
            wide = self._field(X, Y, st["obstacles"], pg.AGENT_RADIUS + self.clearance, near_goal, forbidden)
            # strictly decreasing along the descent: clear nodes beat every other, then plain distance
            dist = np.where(np.isfinite(wide), wide, 1e6 + dist)
        self._ox, self._oy, self._dist = ox, oy, dist

    @staticmethod
    def _field(X, Y, obstacles, r, near_goal, forbidden) -> np.ndarray:
        """Breadth-first distance (moves) to the goal nodes for an agent of radius ``r`` (inf = unreachable)."""
        free = np.ones(X.shape, dtype=bool)
        for x0, y0, x1, y1 in obstacles:
            dx = X - np.clip(X, x0, x1)
            dy = Y - np.clip(Y, y0, y1)
            free &= dx * dx + dy * dy > r * r
        goal = free & near_goal
        # allowed[a][i, j]: move a from node (i, j) is allowed and lands on a free node
        shifts = ((1, 0), (-1, 0), (0, 1), (0, -1))
        allowed = []
        for a, (di, dj) in enumerate(shifts):
            ok = free & ~forbidden[a]
            nxt = np.zeros_like(free)
            src = (slice(max(0, -di), X.shape[0] - max(0, di)), slice(max(0, -dj), X.shape[1] - max(0, dj)))
            dst = (slice(max(0, di), X.shape[0] - max(0, -di)), slice(max(0, dj), X.shape[1] - max(0, -dj)))
            nxt[src] = free[dst]
            allowed.append(ok & nxt)
        dist = np.full(X.shape, np.inf)
        dist[goal] = 0.0
        frontier = goal.copy()
        k = 0
        while frontier.any():
            k += 1
            new = np.zeros_like(frontier)
            for a, (di, dj) in enumerate(shifts):
                # predecessors q of frontier nodes p = q + d_a
                pred = np.zeros_like(frontier)
                src = (slice(max(0, -di), X.shape[0] - max(0, di)), slice(max(0, -dj), X.shape[1] - max(0, dj)))
                dst = (slice(max(0, di), X.shape[0] - max(0, -di)), slice(max(0, dj), X.shape[1] - max(0, -dj)))
                pred[src] = frontier[dst]
                new |= pred & allowed[a]
            new &= np.isinf(dist)
            dist[new] = k
            frontier = new
        return dist


class OutdoorExpert:
    """Turn toward the instructed target until the heading error is within half a turn step, then walk.

    Reads the true pose and target.  It never walks backwards.  If the spec
    forbids ``Forward`` (facing a boundary inside the 2 m band), it turns
    instead; turning is never restricted by the paper's spec.
    """

    def __init__(self, tolerance: float = 0.25):
        self.tolerance = float(tolerance)  # rad; a turn is 0.5 rad

    def act(self, env) -> int:
        """The expert action (0 Forward, 2 TurnLeft, 3 TurnRight) for the env's current state."""
        from fearl.envs import outdoor as od

        e = _unwrap(env)
        st = e.privileged_state()
        x, y, psi = (float(v) for v in st["pose"])
        tx, ty = st["targets"][st["goal"]]
        err = od.wrap_angle(math.atan2(ty - y, tx - x) - psi)
        turn = 2 if err > 0 else 3
        want = 0 if abs(err) <= self.tolerance else turn
        forbidden = e.monitor.forbidden(od.safety_vector(x, y, psi))
        for a in (want, turn, 5 - turn, 1):
            if a not in forbidden:
                return int(a)
        raise EnvError(f"the outdoor spec forbids every action at pose {(x, y, psi)}")


EXPERTS = {"playground": PlaygroundExpert, "outdoor": OutdoorExpert}


def expert_for(env, *, clearance: int = 0):
    """A fresh expert for ``env`` (Playground, Outdoor, or Indoor via :mod:`fearl.envs.indoor_expert`).

    ``clearance`` (px) is the Playground expert's margin to obstacles; other experts ignore it.
    """
    from fearl.envs.outdoor import OutdoorNavEnv
    from fearl.envs.playground import PlaygroundEnv

    e = _unwrap(env)
    if isinstance(e, PlaygroundEnv):
        return PlaygroundExpert(clearance=clearance)
    if isinstance(e, OutdoorNavEnv):
        return OutdoorExpert()
    if type(e).__name__ == "IndoorNavEnv":
        from fearl.envs.indoor_expert import IndoorExpert

        return IndoorExpert()
    raise EnvError(f"no expert for {type(e).__name__}")
