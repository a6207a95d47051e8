"""Indoor Navigation world: random layouts, their occupancy grid, and the MuJoCo model.

World frame: metres, ``x`` east, ``y`` north, the arena is ``[-3, 3]^2``.  The
four walls are 0.15 m thick and lie *inside* that square (inner faces at
``+-2.85``), so everything in the scene has coordinates in ``[-3, 3]``.

A layout (drawn by :func:`generate_layout` from a ``np.random.Generator``):

* 3 goal regions: discs of radius :data:`GOAL_RADIUS` on the floor (red 0,
  green 1, blue 2), centres at least 0.85 m from the walls' inner faces... see
  :class:`LayoutConfig` for every number; centres pairwise >= 2.0 m apart.
* 3..6 obstacles, each an axis-aligned box (half sides 0.15..0.40 m) or a
  cylinder (radius 0.15..0.35 m), 0.5 m tall; they keep 0.15 m off the goal
  discs and the walls.
* the robot start pose ``(x, y, yaw)``: at least ``start_clearance`` from every
  wall/obstacle and 0.3 m off every goal disc, yaw uniform in ``[-pi, pi)``.
* accepted only if every goal is reachable from the start for the robot's
  turning disc (occupancy grid inflated by ``plan_clearance``); otherwise the
  draw is repeated (same generator, so the result is still a function of the
  seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fearl.envs.stretch import StretchGeometry, stretch_geometry

ARENA_HALF = 3.0  #: arena is [-ARENA_HALF, ARENA_HALF]^2 (m)
WALL_THICKNESS = 0.15  #: m (paper)
INNER_HALF = ARENA_HALF - WALL_THICKNESS  #: walls' inner faces at +-INNER_HALF
WALL_HEIGHT = 0.5
OBSTACLE_HEIGHT = 0.5
GOAL_RADIUS = 0.4  #: m; FEARL's choice (paper silent)
GOAL_COLORS_RGB = ((220, 40, 40), (40, 170, 60), (40, 80, 220))
WALL_RGB = (80, 80, 88)  #: walls in the top-down image
OBSTACLE_RGB = (130, 92, 56)  #: obstacles in the top-down image


@dataclass(frozen=True)
class Obstacle:
    """An obstacle standing on the floor.

    Attributes:
        kind: ``"box"`` (axis-aligned) or ``"cylinder"``.
        x, y: centre (m).
        hx, hy: half sides of a box (m); for a cylinder both equal its radius.
    """

    kind: str
    x: float
    y: float
    hx: float
    hy: float

    def distance(self, px, py):
        """Euclidean distance from points ``(px, py)`` to the obstacle (0 inside)."""
        px = np.asarray(px, dtype=np.float64)
        py = np.asarray(py, dtype=np.float64)
        if self.kind == "cylinder":
            return np.maximum(np.hypot(px - self.x, py - self.y) - self.hx, 0.0)
        dx = np.maximum(np.abs(px - self.x) - self.hx, 0.0)
        dy = np.maximum(np.abs(py - self.y) - self.hy, 0.0)
        return np.hypot(dx, dy)


@dataclass(frozen=True)
class IndoorLayout:
    """One arena: obstacles, goal regions and the robot's start pose.

    Attributes:
        obstacles: the obstacles (walls are implicit).
        goals: ``(3, 2)`` goal-disc centres (m), index = goal id (red, green, blue).
        goal_radius: radius of each goal disc (m).
        start: robot start pose ``(x, y, yaw)`` (m, m, rad).
    """

    obstacles: tuple[Obstacle, ...]
    goals: np.ndarray
    start: tuple[float, float, float]
    goal_radius: float = GOAL_RADIUS

    def __post_init__(self) -> None:
        g = np.array(self.goals, dtype=np.float64, copy=True).reshape(3, 2)
        g.setflags(write=False)
        object.__setattr__(self, "goals", g)
        object.__setattr__(self, "start", tuple(float(v) for v in self.start))

    @classmethod
    def empty(cls, start=(0.0, 0.0, 0.0), goals=((-2.0, 2.0), (2.0, 2.0), (0.0, -2.0))) -> "IndoorLayout":
        """An arena with walls only (for tests / analytic LiDAR checks)."""
        return cls(obstacles=(), goals=np.asarray(goals, dtype=np.float64), start=start)

    def clearance(self, px, py):
        """Distance from points to the nearest wall face or obstacle (m; <= 0 outside the free square)."""
        px = np.asarray(px, dtype=np.float64)
        py = np.asarray(py, dtype=np.float64)
        d = np.minimum(INNER_HALF - np.abs(px), INNER_HALF - np.abs(py))
        for o in self.obstacles:
            d = np.minimum(d, o.distance(px, py))
        return d


@dataclass(frozen=True)
class LayoutConfig:
    """Numbers of the random layout generator (all metres unless noted)."""

    n_obstacles: tuple[int, int] = (3, 6)  #: inclusive range
    box_half: tuple[float, float] = (0.15, 0.40)
    cylinder_radius: tuple[float, float] = (0.15, 0.35)
    goal_wall_margin: float = 0.45  #: goal centre to wall inner face, at least
    goal_separation: float = 2.0  #: between goal centres, at least
    obstacle_goal_gap: float = 0.15  #: obstacle to goal-disc edge, at least
    obstacle_wall_gap: float = 0.15
    start_clearance: float = 0.45  #: robot centre to walls/obstacles, at least
    start_goal_gap: float = 0.3  #: robot centre to goal-disc edges, at least
    plan_clearance: float = 0.40  #: reachability is checked for this clearance
    grid_resolution: float = 0.05
    max_tries: int = 200


DEFAULT_LAYOUT = LayoutConfig()


def _draw_goals(rng: np.random.Generator, cfg: LayoutConfig) -> np.ndarray:
    lim = INNER_HALF - cfg.goal_wall_margin
    while True:
        g = rng.uniform(-lim, lim, size=(3, 2))
        d = [np.hypot(*(g[i] - g[j])) for i in range(3) for j in range(i + 1, 3)]
        if min(d) >= cfg.goal_separation:
            return g


def _draw_obstacles(rng: np.random.Generator, goals: np.ndarray, cfg: LayoutConfig) -> tuple[Obstacle, ...]:
    n = int(rng.integers(cfg.n_obstacles[0], cfg.n_obstacles[1] + 1))
    out: list[Obstacle] = []
    for _ in range(50 * n):
        if len(out) == n:
            break
        if rng.random() < 0.5:
            hx, hy = (float(v) for v in rng.uniform(*cfg.box_half, size=2))
            kind = "box"
        else:
            hx = hy = float(rng.uniform(*cfg.cylinder_radius))
            kind = "cylinder"
        lim_x = INNER_HALF - cfg.obstacle_wall_gap - hx
        lim_y = INNER_HALF - cfg.obstacle_wall_gap - hy
        x, y = float(rng.uniform(-lim_x, lim_x)), float(rng.uniform(-lim_y, lim_y))
        o = Obstacle(kind, x, y, hx, hy)
        if np.any(o.distance(goals[:, 0], goals[:, 1]) < GOAL_RADIUS + cfg.obstacle_goal_gap):
            continue
        out.append(o)
    return tuple(out)


def _draw_start(rng, obstacles, goals, cfg: LayoutConfig):
    probe = IndoorLayout(obstacles, goals, (0.0, 0.0, 0.0))
    lim = INNER_HALF - cfg.start_clearance
    for _ in range(200):
        x, y = (float(v) for v in rng.uniform(-lim, lim, size=2))
        if probe.clearance(x, y) < cfg.start_clearance:
            continue
        if np.min(np.hypot(goals[:, 0] - x, goals[:, 1] - y)) < GOAL_RADIUS + cfg.start_goal_gap:
            continue
        return (x, y, float(rng.uniform(-math.pi, math.pi)))
    return None


def generate_layout(rng: np.random.Generator, cfg: LayoutConfig = DEFAULT_LAYOUT) -> IndoorLayout:
    """Draw a random, solvable layout (a pure function of the generator's state).

    Raises:
        RuntimeError: if no solvable layout is found in ``cfg.max_tries`` draws
            (does not happen with the default config; a guard against bad configs).
    """
    for _ in range(cfg.max_tries):
        goals = _draw_goals(rng, cfg)
        obstacles = _draw_obstacles(rng, goals, cfg)
        start = _draw_start(rng, obstacles, goals, cfg)
        if start is None:
            continue
        layout = IndoorLayout(obstacles, goals, start)
        grid = OccupancyGrid.build(layout, cfg.plan_clearance, cfg.grid_resolution)
        if all(grid.connected(start[:2], layout.goals[k], 0.6 * layout.goal_radius) for k in range(3)):
            return layout
    raise RuntimeError(f"no solvable indoor layout in {cfg.max_tries} draws")


def draw_pose(layout: IndoorLayout, rng: np.random.Generator, clearance: float = 0.3) -> tuple[float, float, float]:
    """A robot pose drawn uniformly over the floor where the centre keeps ``clearance`` (m) from every
    wall and obstacle (goal discs included), heading uniform in ``[-pi, pi)`` (rejection sampling)."""
    while True:
        x, y = rng.uniform(-INNER_HALF, INNER_HALF, size=2)
        if float(layout.clearance(x, y)) >= clearance:
            return float(x), float(y), float(rng.uniform(-math.pi, math.pi))


def occupied_pixels(image: np.ndarray) -> np.ndarray:
    """``(S, S)`` bool: the pixels of a top-down view painted exactly :data:`WALL_RGB` or
    :data:`OBSTACLE_RGB` (the rasteriser does not anti-alias)."""
    return np.all(image == WALL_RGB, axis=2) | np.all(image == OBSTACLE_RGB, axis=2)


# --------------------------------------------------------------------------- planning grid
@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """Cells of the arena where the robot's centre may be, for a given clearance.

    Attributes:
        resolution: cell side (m); cell ``(i, j)`` has centre
            ``(-ARENA_HALF + (j + 0.5) * res, -ARENA_HALF + (i + 0.5) * res)``
            (row ``i`` = y, column ``j`` = x).
        clearance_map: ``(n, n)`` distance of each cell centre to the nearest wall/obstacle (m).
        free: ``(n, n)`` bool, ``clearance_map >= clearance``.
        clearance: the clearance the grid was built for (m).
    """

    resolution: float
    clearance_map: np.ndarray
    free: np.ndarray
    clearance: float
    _cache: dict = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, layout: IndoorLayout, clearance: float, resolution: float = 0.05) -> "OccupancyGrid":
        n = int(round(2 * ARENA_HALF / resolution))
        c = -ARENA_HALF + (np.arange(n) + 0.5) * resolution
        X, Y = np.meshgrid(c, c)  # rows = y
        cmap = layout.clearance(X, Y)
        return cls(resolution, cmap, cmap >= clearance, clearance)

    @classmethod
    def from_image(cls, image: np.ndarray, clearance: float) -> "OccupancyGrid":
        """The grid read off a top-down view (no layout needed): one cell per pixel.

        Args:
            image: ``(S, S, 3)`` uint8, north up, covering ``[-ARENA_HALF, ARENA_HALF]^2``
                (:class:`fearl.envs.indoor.IndoorNavEnv`'s ``"image"``): pixels painted exactly
                :data:`WALL_RGB` or :data:`OBSTACLE_RGB` are occupied (the rasteriser does not
                anti-alias), everything else (floor, goal discs, the robot) is free.
            clearance: metres a free cell's centre keeps from occupied pixels.

        Returns:
            A grid of resolution ``2 * ARENA_HALF / S``; a cell's clearance is the distance to the
            nearest occupied pixel centre less half a pixel (an estimate of the distance to its edge).
        """
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[0] != img.shape[1] or img.shape[2] != 3:
            raise ValueError(f"OccupancyGrid.from_image: need a square (S, S, 3) image, got shape {img.shape}")
        return cls.from_occupied(occupied_pixels(img), clearance)

    @classmethod
    def from_occupied(cls, occupied: np.ndarray, clearance: float) -> "OccupancyGrid":
        """:meth:`from_image` from its :func:`occupied_pixels` mask ``(S, S)`` (image rows, row 0 the top)."""
        from scipy.ndimage import distance_transform_edt

        occ = occupied[::-1]  # image row 0 is the top (y max); grid row 0 is y min
        res = 2 * ARENA_HALF / occ.shape[0]
        cmap = np.maximum(distance_transform_edt(~occ) * res - 0.5 * res, 0.0) if occ.any() else np.full(occ.shape, np.inf)
        return cls(res, cmap, cmap >= clearance, clearance)

    @property
    def n(self) -> int:
        return self.free.shape[0]

    def cell(self, x: float, y: float) -> tuple[int, int]:
        """Grid index ``(row, col)`` of a point (clipped into the grid)."""
        j = int(np.clip((x + ARENA_HALF) // self.resolution, 0, self.n - 1))
        i = int(np.clip((y + ARENA_HALF) // self.resolution, 0, self.n - 1))
        return (i, j)

    def center(self, i: int, j: int) -> tuple[float, float]:
        return (-ARENA_HALF + (j + 0.5) * self.resolution, -ARENA_HALF + (i + 0.5) * self.resolution)

    def goal_cells(self, center, radius: float) -> np.ndarray:
        """``(n, n)`` bool: free cells whose centre is within ``radius`` of ``center``."""
        n, res = self.n, self.resolution
        c = -ARENA_HALF + (np.arange(n) + 0.5) * res
        X, Y = np.meshgrid(c, c)
        return self.free & (np.hypot(X - center[0], Y - center[1]) <= radius)

    def connected(self, start, center, radius: float) -> bool:
        """Whether an 8-connected path of free cells joins ``start`` to a cell within ``radius`` of ``center``."""
        from scipy.ndimage import label

        lab, _ = label(self.free, structure=np.ones((3, 3), dtype=bool))
        k = lab[self.cell(float(start[0]), float(start[1]))]
        return bool(k > 0 and np.any(lab[self.goal_cells(center, radius)] == k))

    def cost_to_goal(
        self, layout: IndoorLayout, goal: int, penalty: float = 1.0, penalty_width: float = 0.3
    ) -> np.ndarray:
        """Path cost from every free cell into goal disc ``goal`` of ``layout`` (:meth:`cost_to`)."""
        return self.cost_to(layout.goals[goal], layout.goal_radius, penalty=penalty, penalty_width=penalty_width)

    def cost_to(self, center, radius: float, penalty: float = 1.0, penalty_width: float = 0.3) -> np.ndarray:
        """Path cost from every free cell into the disc ``(center, radius)`` (8-connected Dijkstra).

        A step of length ``l`` between cells costs ``l * (1 + penalty * max(0,
        1 - (clearance - self.clearance) / penalty_width))`` (mean of its two
        cells): low clearance is dearer, so paths keep off obstacles.  Paths run
        through free cells only; the targets are the free cells within 0.6
        radii of the centre (within the radius if none is).  Non-free /
        unreachable cells are ``inf``.  Cached per ``(center, radius, penalty, penalty_width)``.
        """
        center = (float(center[0]), float(center[1]))
        key = (center, float(radius), penalty, penalty_width)
        if key in self._cache:
            return self._cache[key]
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        n, res, free = self.n, self.resolution, self.free
        idx = np.arange(n * n).reshape(n, n)
        pen = 1.0 + penalty * np.clip(1.0 - (self.clearance_map - self.clearance) / penalty_width, 0.0, 1.0)
        rows, cols, w = [], [], []
        for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
            sa = (slice(max(0, -di), n - max(0, di)), slice(max(0, -dj), n - max(0, dj)))  # cell
            sb = (slice(max(0, di), n - max(0, -di)), slice(max(0, dj), n - max(0, -dj)))  # neighbour
            ok = free[sa] & free[sb]
            step = res * math.hypot(di, dj)
            rows.append(idx[sa][ok])
            cols.append(idx[sb][ok])
            w.append(step * 0.5 * (pen[sa][ok] + pen[sb][ok]))
        r, c_, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        ij = (np.concatenate([r, c_]), np.concatenate([c_, r]))
        g = coo_matrix((np.concatenate([ww, ww]), ij), shape=(n * n,) * 2)
        target = self.goal_cells(center, 0.6 * radius)  # free cells well inside the disc
        if not target.any():
            target = self.goal_cells(center, radius)
        src = idx[target]
        if src.size == 0:
            dist = np.full((n, n), np.inf)
        else:
            dist = dijkstra(g.tocsr(), directed=False, indices=src, min_only=True).reshape(n, n)
        dist[~free] = np.inf
        self._cache[key] = dist
        return dist

    def pursuit(self, cost: np.ndarray, x: float, y: float, steps: int) -> tuple[float, float] | None:
        """The point ``steps`` cells down the cost field ``cost`` from the cell of ``(x, y)``.

        Steepest descent over the 8 neighbours, stopping early at a local minimum.  Off the
        plan (the cell's cost is ``inf``) it returns the nearest planned cell's centre, and
        ``None`` when the walk ends in a target cell (cost 0: aim at the disc's centre) or
        nothing is planned at all.
        """
        i, j = self.cell(x, y)
        if not np.isfinite(cost[i, j]):
            fi, fj = np.nonzero(np.isfinite(cost))
            if fi.size == 0:
                return None
            k = int(np.argmin((fi - i) ** 2 + (fj - j) ** 2))
            return self.center(int(fi[k]), int(fj[k]))
        n = self.n
        for _ in range(steps):
            best = (cost[i, j], i, j)
            for di in (-1, 0, 1):
                for dj in (-1, 0, 1):
                    a, b = i + di, j + dj
                    if 0 <= a < n and 0 <= b < n and cost[a, b] < best[0]:
                        best = (cost[a, b], a, b)
            if best[1:] == (i, j):
                break
            i, j = best[1], best[2]
        if cost[i, j] == 0.0:
            return None
        return self.center(i, j)


# --------------------------------------------------------------------------- MuJoCo model
ROBOT_BODY = "stretch_base"
OBSTACLE_GROUP = 0  #: geom group of walls and obstacles (what the LiDAR sees)
ROBOT_GROUP = 1
GOAL_GROUP = 2


def model_xml(layout: IndoorLayout, geom: StretchGeometry | None = None) -> str:
    """MJCF text of the arena, the obstacles, the goal discs and the robot base.

    The robot is one body with a free joint and a box geom = the Stretch 2
    footprint (height = base height); its pose is *written* by the env (exact
    unicycle kinematics), MuJoCo is used for ray casting and contact detection
    only.  There is no floor geom (nothing to collide with), and goal discs
    have ``contype = conaffinity = 0`` and their own geom group so neither
    contacts nor the LiDAR see them.
    """
    g = geom or stretch_geometry()
    (cx, cy), (hx, hy) = g.footprint_center, g.footprint_half_extents
    hz = 0.5 * g.body_height
    h, t = INNER_HALF, WALL_THICKNESS
    wl = []
    wh = 0.5 * WALL_HEIGHT
    # walls: north/south span the full width, east/west fill between them
    for name, pos, size in (
        ("wall_n", (0, h + t / 2), (ARENA_HALF, t / 2)),
        ("wall_s", (0, -h - t / 2), (ARENA_HALF, t / 2)),
        ("wall_e", (h + t / 2, 0), (t / 2, h)),
        ("wall_w", (-h - t / 2, 0), (t / 2, h)),
    ):
        wl.append(
            f'<geom name="{name}" type="box" pos="{pos[0]:.17g} {pos[1]:.17g} {wh}" '
            f'size="{size[0]:.17g} {size[1]:.17g} {wh}" group="{OBSTACLE_GROUP}" rgba=".35 .35 .38 1"/>'
        )
    oh = 0.5 * OBSTACLE_HEIGHT
    for k, o in enumerate(layout.obstacles):
        if o.kind == "box":
            wl.append(
                f'<geom name="obstacle_{k}" type="box" pos="{o.x:.17g} {o.y:.17g} {oh}" '
                f'size="{o.hx:.17g} {o.hy:.17g} {oh}" group="{OBSTACLE_GROUP}" rgba=".55 .4 .25 1"/>'
            )
        else:
            wl.append(
                f'<geom name="obstacle_{k}" type="cylinder" pos="{o.x:.17g} {o.y:.17g} {oh}" '
                f'size="{o.hx:.17g} {oh}" group="{OBSTACLE_GROUP}" rgba=".55 .4 .25 1"/>'
            )
    for k, (gx, gy) in enumerate(layout.goals):
        r, gg, b = (c / 255 for c in GOAL_COLORS_RGB[k])
        wl.append(
            f'<geom name="goal_{k}" type="cylinder" pos="{gx:.17g} {gy:.17g} 0.001" '
            f'size="{layout.goal_radius:.17g} 0.001" contype="0" conaffinity="0" group="{GOAL_GROUP}" '
            f'rgba="{r:.3f} {gg:.3f} {b:.3f} 0.6"/>'
        )
    static = "\n    ".join(wl)
    return f"""<mujoco model="fearl_indoor_nav">
  <option timestep="0.05" gravity="0 0 0"/>
  <worldbody>
    {static}
    <body name="{ROBOT_BODY}" pos="0 0 0">
      <freejoint name="base_free"/>
      <geom name="footprint" type="box" pos="{cx:.17g} {cy:.17g} {hz:.17g}" size="{hx:.17g} {hy:.17g} {hz:.17g}"
            group="{ROBOT_GROUP}" mass="20" rgba=".9 .9 .9 1"/>
      <site name="lidar" pos="{g.lidar_xyz[0]:.17g} {g.lidar_xyz[1]:.17g} {g.lidar_xyz[2]:.17g}" size="0.03"/>
    </body>
  </worldbody>
</mujoco>
"""
