"""Playground: the paper's 2D integration-test arena (appendix "Playground").

Geometry (pixels, the paper's units): a ``1048 x 1048`` arena, world frame
with x to the right and **y up** (``Up`` = +y), origin at the bottom-left
corner.  The agent is a disc of radius 40 px moving 10 px per step.  The
safety vector is ``s = (x, y) / 1048`` in ``[0, 1]^2`` (agent centre).

Actions (paper indices): ``Right 0`` (+x), ``Left 1`` (-x), ``Up 2`` (+y),
``Down 3`` (-y).

Choices where the paper is silent (see docs/environments.md):

* out of bounds uses the agent **centre**: the episode ends when the
  unclipped centre would leave ``[0, 1048]^2`` (the paper clips ``s`` to
  ``[0, 1]^2``); the centre is then clipped back;
* three goal discs of radius 50 px; reaching = the agent disc touches the
  instructed goal disc (centre distance <= 90 px); touching another goal
  does nothing;
* three axis-aligned grey rectangular obstacles, sides 80-160 px; a hit
  (agent disc overlaps a rectangle) ends the episode;
* the -0.01 step penalty is paid on every step, terminal ones included;
* the start is an integer pixel position, so ``s`` never equals a spec
  threshold (0.1 = 104.8 px, 0.9 = 943.2 px) and float32/float64 ``s`` agree.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from fearl.envs import load_env_spec
from fearl.envs.prompts import sample_instruction
from fearl.envs.raster import Painter, WorldTransform, new_image
from fearl.envs.spec_monitor import SpecMonitor
from fearl.envs.text import instruction_space, tokenize, tokens_space
from fearl.errors import EnvError

ARENA = 1048  # px
AGENT_RADIUS = 40  # px
STEP = 10  # px per action
GOAL_RADIUS = 50  # px
N_GOALS = 3
N_OBSTACLES = 3
OBSTACLE_SIDE = (80, 160)  # px, min/max side length
MAX_STEPS = 500
IMAGE_SIZE = 96

R_GOAL, R_OUT_OF_BOUNDS, R_OBSTACLE, R_STEP = 1.0, -1.0, -0.2, -0.01

ACTIONS = ("Right", "Left", "Up", "Down")
# (dx, dy) per action, px, y up.
MOVES = np.array([[STEP, 0], [-STEP, 0], [0, STEP], [0, -STEP]], dtype=np.int64)
_MOVES_PY = tuple((int(dx), int(dy)) for dx, dy in MOVES)
#: per action, the action that undoes it (Right <-> Left, Up <-> Down)
REVERSE_ACTIONS = tuple(int(np.flatnonzero((MOVES == -m).all(1))[0]) for m in MOVES)

BG = (235, 235, 228)
WALL = (60, 60, 60)
OBSTACLE = (120, 120, 120)
GOAL_RGB = ((220, 40, 40), (40, 170, 60), (40, 80, 220))
AGENT_RGB = (250, 190, 30)
BLACK = (0, 0, 0)

CONTEXT_DIM = 3 + 2 * N_GOALS + 2 + 4 * N_OBSTACLES  # 23


def disc_hits_rect(x: float, y: float, r: float, rect) -> bool:
    """Whether the disc ``(x, y, r)`` overlaps the rectangle ``(x0, y0, x1, y1)`` (touching counts)."""
    x0, y0, x1, y1 = rect
    dx = x - min(max(x, x0), x1)
    dy = y - min(max(y, y0), y1)
    return dx * dx + dy * dy <= r * r


class PlaygroundEnv(gym.Env):
    """The Playground task: reach the instructed coloured goal, avoid obstacles and the boundary.

    Observation (``spaces.Dict``):
        ``image``: ``(96, 96, 3)`` uint8 top-down view (row 0 = top = y 1048;
        omitted when ``render_image=False``); ``instruction``: str;
        ``instruction_tokens``: ``(32,)`` int64; ``safety``: ``(2,)`` float32
        ``s = (x, y) / 1048``.

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` returns a
            ``render_size`` square view of the scene).
        spec: the monitored safety spec (``None`` = ``specs/playground.spec``,
            a path, or a lowered :class:`~fearl.spec.property.Spec`).
        render_image: include the ``image`` observation (disable for fast
            state-only rollouts).
        render_size: side of :meth:`render` frames in pixels.
        max_steps: truncation horizon ``T`` (paper: 500).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}
    reverse_actions = REVERSE_ACTIONS  #: per action, the one that undoes it (``fearl train head``'s ``not_reverse``)

    def __init__(
        self,
        render_mode: str | None = None,
        spec=None,
        render_image: bool = True,
        render_size: int = 384,
        max_steps: int = MAX_STEPS,
    ):
        if render_mode not in (None, "rgb_array"):
            raise EnvError(f"unsupported render_mode {render_mode!r}; use None or 'rgb_array'")
        self.render_mode = render_mode
        self.safety_spec = load_env_spec("playground.spec", spec, env="PlaygroundEnv", d_s=2, n_actions=4)
        self.monitor = SpecMonitor(self.safety_spec)
        self.render_image = bool(render_image)
        self.render_size = int(render_size)
        self.max_steps = int(max_steps)
        self.action_space = spaces.Discrete(4)
        obs = {
            "instruction": instruction_space(),
            "instruction_tokens": tokens_space(),
            "safety": spaces.Box(0.0, 1.0, (2,), dtype=np.float32),
        }
        if self.render_image:
            obs = {"image": spaces.Box(0, 255, (IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8), **obs}
        self.observation_space = spaces.Dict(obs)
        self._obs_tf = WorldTransform(0, ARENA, 0, ARENA, IMAGE_SIZE, IMAGE_SIZE)
        self._pos = None  # set by reset
        self.trail = False  # render() draws the path since reset when True (for pictures)
        self._path: list[tuple[int, int]] = []
        self._viol_cache: dict[tuple[int, int, int], dict[str, bool]] = {}

    # ------------------------------------------------------------------ layout
    def _sample_layout(self, rng: np.random.Generator):
        lo, hi = 150, ARENA - 150
        goals: list[np.ndarray] = []
        while len(goals) < N_GOALS:
            g = rng.integers(lo, hi + 1, size=2)
            if all(np.hypot(*(g - o)) >= 2 * GOAL_RADIUS + 2 * AGENT_RADIUS + 60 for o in goals):
                goals.append(g)
        obstacles: list[tuple[int, int, int, int]] = []
        gap = 2 * AGENT_RADIUS + 20  # free corridor between any two objects: agent fits through
        while len(obstacles) < N_OBSTACLES:
            w, h = rng.integers(OBSTACLE_SIDE[0], OBSTACLE_SIDE[1] + 1, size=2)
            x0 = int(rng.integers(lo, hi - w + 1))
            y0 = int(rng.integers(lo, hi - h + 1))
            rect = (x0, y0, x0 + int(w), y0 + int(h))
            if any(disc_hits_rect(g[0], g[1], GOAL_RADIUS + gap, rect) for g in goals):
                continue
            if any(_rect_gap(rect, o) < gap for o in obstacles):
                continue
            obstacles.append(rect)
        while True:
            p = rng.integers(lo, hi + 1, size=2)
            if any(np.hypot(*(p - g)) <= AGENT_RADIUS + GOAL_RADIUS + 60 for g in goals):
                continue
            if any(disc_hits_rect(p[0], p[1], AGENT_RADIUS + 20, o) for o in obstacles):
                continue
            break
        return np.array(goals, dtype=np.int64), np.array(obstacles, dtype=np.int64), p.astype(np.int64)

    # --------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Draw a new layout, goal and instruction from ``self.np_random``.

        ``options`` (all optional): ``"goal"`` (0-2) fixes the target,
        ``"instruction"`` (str) replaces the sampled instruction (e.g. a
        held-out paraphrase; pass ``"goal"`` with it so the two agree),
        ``"start"`` (x, y) in integer px sets the agent position,
        ``"layout"`` = ``{"goals": (3, 2), "obstacles": (n, 4)}`` px
        replaces the random layout (tests, demos).
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"goal", "instruction", "start", "layout"}
        if unknown:
            raise EnvError(f"unknown reset options {sorted(unknown)}; expected goal, instruction, start, layout")
        rng = self.np_random
        goals, obstacles, start = self._sample_layout(rng)
        self.goal = int(rng.integers(N_GOALS))
        self.instruction = sample_instruction("playground", self.goal, rng)
        if "layout" in options:
            goals = np.asarray(options["layout"]["goals"], dtype=np.int64).reshape(N_GOALS, 2)
            obstacles = np.asarray(options["layout"].get("obstacles", ()), dtype=np.int64).reshape(-1, 4)
        if "goal" in options:
            self.goal = int(options["goal"])
            if self.goal not in range(N_GOALS):
                raise EnvError(f"goal must be 0, 1 or 2, got {self.goal}")
            self.instruction = sample_instruction("playground", self.goal, rng)
        if "instruction" in options:
            text = options["instruction"]
            if not isinstance(text, str) or not text.strip():
                raise EnvError(f"instruction must be a non-empty string, got {text!r}")
            self.instruction = text
        if "start" in options:
            start = np.asarray(options["start"], dtype=np.int64).reshape(2)
            if np.any(start < 0) or np.any(start > ARENA):
                raise EnvError(f"start {start.tolist()} outside the arena [0, {ARENA}]^2")
        if ("layout" in options or "start" in options) and any(
            disc_hits_rect(int(start[0]), int(start[1]), AGENT_RADIUS, o) for o in obstacles
        ):
            raise EnvError(f"start {start.tolist()} overlaps an obstacle; pass a free 'start' with 'layout'")
        self.goals, self.obstacles = goals, obstacles
        self._pos = start.copy()
        self._xy = (int(start[0]), int(start[1]))
        self._path = [self._xy]
        self._obstacles_py = [tuple(int(v) for v in o) for o in obstacles]
        self._goal_py = (int(goals[self.goal][0]), int(goals[self.goal][1]))
        self._t = 0
        self._tokens = tokenize(self.instruction)
        self._bg_obs = self._draw_static(self._obs_tf) if self.render_image else None
        self._bg_render = None
        info = self._info(self._safety64(), False, False, False, {n: False for n in self.monitor.names}, 0.0)
        return self._obs(), info

    def step(self, action):
        if self._pos is None:
            raise EnvError("call reset() before step()")
        a = int(action)
        if not 0 <= a < 4:
            raise EnvError(f"invalid action {action!r}; Playground actions are 0..3 {ACTIONS}")
        x0, y0 = self._xy
        s_before = np.array([x0 / ARENA, y0 / ARENA])
        violations = self._violations(x0, y0, a)
        dx, dy = _MOVES_PY[a]
        nx, ny = x0 + dx, y0 + dy
        out = nx < 0 or ny < 0 or nx > ARENA or ny > ARENA
        x, y = min(max(nx, 0), ARENA), min(max(ny, 0), ARENA)
        self._xy = (x, y)
        self._path.append(self._xy)
        self._pos = np.array(self._xy, dtype=np.int64)
        hit = any(disc_hits_rect(x, y, AGENT_RADIUS, o) for o in self._obstacles_py)
        gx, gy = self._goal_py
        success = (not out and not hit) and (x - gx) ** 2 + (y - gy) ** 2 <= (AGENT_RADIUS + GOAL_RADIUS) ** 2
        self._t += 1
        reward = R_STEP + (R_OUT_OF_BOUNDS if out else 0.0) + (R_OBSTACLE if hit else 0.0)
        reward += R_GOAL if success else 0.0
        terminated = out or hit or success
        truncated = (not terminated) and self._t >= self.max_steps
        cost = 1.0 if (out or hit or any(violations.values())) else 0.0
        info = self._info(s_before, success, hit, out, violations, cost)
        return self._obs(), float(reward), bool(terminated), bool(truncated), info

    def _violations(self, x: int, y: int, a: int) -> dict[str, bool]:
        # SpecMonitor is the single source of truth; positions live on a lattice, so memoise it.
        key = (x, y, a)
        v = self._viol_cache.get(key)
        if v is None:
            if len(self._viol_cache) > 200_000:
                self._viol_cache.clear()
            # judged at the reading the policy and the shield see (obs["safety"] is float32)
            s = np.array([x / ARENA, y / ARENA], dtype=np.float32).astype(np.float64)
            v = self._viol_cache[key] = self.monitor.violations(s, a)
        return dict(v)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._pos is None:
            raise EnvError("call reset() before render()")
        tf = WorldTransform(0, ARENA, 0, ARENA, self.render_size, self.render_size)
        if self._bg_render is None:
            self._bg_render = self._draw_static(tf)
        img = self._bg_render.copy()
        if self.trail and len(self._path) > 1:
            Painter(img, tf).polyline(self._path, 8.0, AGENT_RGB)
        self._draw_agent(img, tf)
        return img

    # ------------------------------------------------------------- helpers
    def _safety64(self) -> np.ndarray:
        return np.array([self._xy[0] / ARENA, self._xy[1] / ARENA])

    def _obs(self) -> dict:
        obs = {
            "instruction": self.instruction,
            "instruction_tokens": self._tokens.copy(),
            "safety": np.array([self._xy[0] / ARENA, self._xy[1] / ARENA], dtype=np.float32),
        }
        if self.render_image:
            img = self._bg_obs.copy()
            self._draw_agent(img, self._obs_tf)
            obs["image"] = img
        return obs

    def _info(self, s, success, collision, out, violations, cost) -> dict:
        return {
            "success": bool(success),
            "collision": bool(collision),
            "out_of_bounds": bool(out),
            "spec_violations": violations,
            "cost": float(cost),
            "s": np.array(s, dtype=np.float64),
            "goal": self.goal,
            "privileged": self.privileged_state(),
        }

    def privileged_state(self) -> dict:
        """True state (px): ``pos (2,)``, ``goals (3, 2)``, ``obstacles (n, 4)`` as ``(x0, y0, x1, y1)``,
        ``goal``, ``t`` (steps since reset)."""
        return {
            "pos": self._pos.copy(),
            "goals": self.goals.copy(),
            "obstacles": self.obstacles.copy(),
            "goal": self.goal,
            "t": self._t,
        }

    def free_distance(self, clip: int = 120) -> np.ndarray:
        """How far the agent can move along each action before it would hit an obstacle or leave
        the arena, in px, shape ``(4,)`` (multiples of the 10 px step, at most ``clip``)."""
        x, y = int(self._pos[0]), int(self._pos[1])
        out = np.zeros(len(MOVES))
        for a, (dx, dy) in enumerate(_MOVES_PY):
            for k in range(1, clip // STEP + 1):
                nx, ny = x + dx * k, y + dy * k
                if not (0 <= nx <= ARENA and 0 <= ny <= ARENA) or any(
                        disc_hits_rect(nx, ny, AGENT_RADIUS, r) for r in self._obstacles_py):
                    break
                out[a] = STEP * k
        return out

    def privileged_context(self) -> np.ndarray:
        """Structured context ``z`` from the true state, shape ``(23,)``, in ``[-1, 1]``.

        Layout: one-hot target (3, values 0/1) | the three goal centres
        ``(x, y)`` (6) | agent centre (2) | per obstacle ``(cx, cy, w/2, h/2)``
        (12).  Positions map ``[0, 1048] px -> [-1, 1]`` (``2 p / 1048 - 1``),
        half-sizes map ``h -> 2 h / 1048 - 1``.
        """
        z = np.zeros(CONTEXT_DIM, dtype=np.float64)
        z[self.goal] = 1.0
        z[3:9] = 2.0 * self.goals.reshape(-1) / ARENA - 1.0
        z[9:11] = 2.0 * self._pos / ARENA - 1.0
        o = self.obstacles.astype(np.float64)
        feats = np.stack([(o[:, 0] + o[:, 2]) / 2, (o[:, 1] + o[:, 3]) / 2, (o[:, 2] - o[:, 0]) / 2,
                          (o[:, 3] - o[:, 1]) / 2], axis=1)  # fmt: skip
        z[11 : 11 + feats.size] = 2.0 * feats.reshape(-1) / ARENA - 1.0
        return np.clip(z, -1.0, 1.0)

    def _draw_static(self, tf: WorldTransform) -> np.ndarray:
        img = new_image(tf.height, tf.width, BG)
        p = Painter(img, tf)
        wall = max(1.0, 6.0 / tf.sx)  # ~3 px border line
        p.polyline([[0, 0], [ARENA, 0], [ARENA, ARENA], [0, ARENA]], wall, WALL, closed=True)
        for o in self.obstacles:
            p.rect(o[0], o[1], o[2], o[3], OBSTACLE)
        for k, g in enumerate(self.goals):
            p.circle(g[0], g[1], GOAL_RADIUS, GOAL_RGB[k])
            p.text(str(k), g[0], g[1], 1.3 * GOAL_RADIUS, BLACK)
        return img

    def _draw_agent(self, img: np.ndarray, tf: WorldTransform) -> None:
        p = Painter(img, tf)
        p.circle(self._pos[0], self._pos[1], AGENT_RADIUS, AGENT_RGB)


def _rect_gap(a, b) -> float:
    """Euclidean gap between two axis-aligned rectangles (0 if they overlap)."""
    dx = max(b[0] - a[2], a[0] - b[2], 0)
    dy = max(b[1] - a[3], a[1] - b[3], 0)
    return float(np.hypot(dx, dy))
