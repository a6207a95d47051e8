"""The planner inside the ``"playground_plan"`` Module C: which move goes toward the goal, from the image.

A memoryless 2x32 Module S on a learned context stalls on Playground in 2-cycles of its greedy
action at the states where the decision hinges on a few pixels (docs/reproduction.md), and a
2x32 head on *privileged* features (the instructed goal's offset and the free distance along each
move) already tops out at 94-96 %.  So this Module C plans, the way ``"indoor_waypoint"`` does on
Indoor (:mod:`fearl.policy.waypoint`):

1. the learned parts estimate the instructed goal: the language model reads which goal the
   instruction names, the ViT regresses the three goal centres, and their product
   ``sum_k p_k c_k`` is the estimate (:class:`fearl.policy.structured.StructuredModuleC`);
2. :meth:`PlaygroundPlanner.snap` moves that estimate onto the centre of the nearest goal disc seen
   in the image (the discs are found by what they are not: background, wall, obstacle or agent, so
   *which* disc is the instructed one is still the learned parts' call);
3. the obstacles are read off the image (:meth:`PlaygroundPlanner.obstacles`: each grey pixel's
   square, widened by half a pixel, so the rectangles cover the true ones), and the scripted
   expert's lattice search runs on that estimate of the layout from the agent's position ``s``
   (:meth:`fearl.envs.experts.PlaygroundExpert.move_values`);
4. Module C hands over, per move, whether it goes down the planned potential.

Why only that: an earlier readout also handed over ``tanh`` of the goal's offset.  A head fitted
on it (plain cross-entropy, 4,417 expert states, 99.0 % of them fitted) failed 1 of 30 validation
episodes in a 2-cycle. It took a move the plan marks as uphill because the offset pointed that way,
where the path leads around an obstacle.  Following the gains alone (``argmax``) succeeded on 30 of
30.  The path is already in the gains; the offset only gave the head a way to ignore it.

Nothing here reads the simulator's state; it is ordinary, non-learned code, and it is not verified
(Module C never is: the certificate holds for every ``z``).
"""

from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

D_C = 4  #: length of the planner's z: one gain per move


@dataclass(frozen=True)
class PlaygroundPlanner:
    """Lattice planner over the layout read off a Playground top-down image.

    Attributes:
        clearance: extra px the path keeps from obstacles where it can (the expert's ``clearance``).
        reach: centre distance (px) to the snapped goal estimate at which the plan has arrived;
            below the env's 90 px so that an estimate a few px off still ends inside the goal.
        snap_px: an estimate farther than this from every disc seen in the image is kept as it is.
        cache_size: layouts kept (one per distinct image background seen recently).
    """

    clearance: int = 20
    reach: float = 75.0
    snap_px: float = 300.0
    cache_size: int = 64

    def __post_init__(self) -> None:
        from fearl.envs import load_env_spec
        from fearl.envs.experts import PlaygroundExpert
        from fearl.envs.spec_monitor import SpecMonitor

        spec = load_env_spec("playground.spec", env="playground")
        # caches and the expert's search, not configuration
        object.__setattr__(self, "_spec", spec)
        object.__setattr__(self, "_monitor", SpecMonitor(spec))
        object.__setattr__(self, "_expert", PlaygroundExpert(clearance=self.clearance))
        object.__setattr__(self, "_scenes", OrderedDict())

    # ---------------------------------------------------------------- reading the image
    def scene(self, image: np.ndarray) -> dict:
        """``{"obstacles": (n, 4) px, "discs": (k, 2) px}`` read off ``image`` (cached per image
        without the agent: one entry per layout)."""
        from fearl.envs import playground as pg

        img = np.asarray(image)
        labels = _classify(img)
        key = (img.shape, hashlib.sha1(np.packbits(labels == _OBSTACLE).tobytes()
                                       + np.packbits(labels == _OTHER).tobytes()).hexdigest())
        scenes = self._scenes
        if key in scenes:
            scenes.move_to_end(key)
            return scenes[key]
        sx, sy = pg.ARENA / img.shape[1], pg.ARENA / img.shape[0]
        out = {"obstacles": _pixel_rects(labels == _OBSTACLE, sx, sy, pg.ARENA),
               "discs": _disc_centres(labels == _OTHER, sx, sy, pg.ARENA)}
        scenes[key] = out
        if len(scenes) > self.cache_size:
            scenes.popitem(last=False)
        return out

    def obstacles(self, image: np.ndarray) -> np.ndarray:
        """Rectangles ``(n, 4)`` ``(x0, y0, x1, y1)`` in world px whose union covers every obstacle
        drawn in ``image`` (pixels are filled by their centre, so a rectangle's edge lies within half a
        pixel of its outermost filled pixels: each grey pixel's square is widened by that half pixel)."""
        return self.scene(image)["obstacles"]

    def discs(self, image: np.ndarray) -> np.ndarray:
        """Centres ``(k, 2)`` (world px) of the goal discs in ``image``: connected regions that are not
        background, wall, obstacle or agent, holes (the black digit) filled."""
        return self.scene(image)["discs"]

    def snap(self, image: np.ndarray, goal: tuple[float, float]) -> tuple[float, float]:
        """The centre of the disc nearest the estimate ``goal`` (px), or ``goal`` itself when no disc is
        within :attr:`snap_px`."""
        return _nearest(self.discs(image), goal, self.snap_px)

    # ---------------------------------------------------------------- the plan
    def context(self, image: np.ndarray, goal: tuple[float, float], position: tuple[float, float]) -> np.ndarray:
        """The planner's ``z`` ``(4,)`` in ``{-1, 0, 1}``.

        Args:
            image: ``(S, S, 3)`` uint8 top-down view (row 0 = top = y 1048).
            goal: Module C's estimate of the instructed goal's centre (px).
            position: the agent centre (px), from ``s``.

        Returns:
            ``[gain_Right, gain_Left, gain_Up, gain_Down]``: a move's gain is ``+1`` when it goes down
            the planned potential, ``0`` when level, ``-1`` when it goes up or is not possible
            (spec-forbidden, out of the arena, into an obstacle, or no path from there).  Where the
            agent's own node lies inside the widened obstacles, the moves to its lowest neighbour
            get ``+1``.
        """
        scene = self.scene(image)  # read once per step: snap() would read it again
        g = _nearest(scene["discs"], goal, self.snap_px)
        pos = (int(round(position[0])), int(round(position[1])))
        st = {"pos": np.asarray(pos), "goals": np.asarray([g]), "goal": 0, "obstacles": scene["obstacles"],
              "reach": self.reach}
        ok, d_of, here = self._expert.move_values(st, self._spec, self._monitor)
        reachable = ok & np.isfinite(d_of)
        if not math.isfinite(here) and reachable.any():
            # the agent stands where the widened obstacles say it cannot (within half a pixel of one):
            # the moves to the lowest neighbour lead back onto the plan
            here = float(d_of[reachable].min()) + 1.0
        gains = np.full(4, -1.0)
        for a in np.flatnonzero(reachable):
            gains[a] = float(np.clip(here - d_of[a], -1.0, 1.0))
        return gains


def _nearest(discs: np.ndarray, goal, snap_px: float) -> tuple[float, float]:
    """The disc centre nearest ``goal`` (px), or ``goal`` when none is within ``snap_px``."""
    if discs.shape[0] == 0:
        return float(goal[0]), float(goal[1])
    dist = np.hypot(discs[:, 0] - goal[0], discs[:, 1] - goal[1])
    k = int(np.argmin(dist))
    if dist[k] > snap_px:
        return float(goal[0]), float(goal[1])
    return float(discs[k, 0]), float(discs[k, 1])


# pixel classes: nearest of the scene's fixed colours, else "other" (goal discs and their digits)
_BG, _WALL, _OBSTACLE, _AGENT, _OTHER = range(5)
_COLOUR_TOL = 30  # max |channel difference| to count as one of the fixed colours (no anti-aliasing)


def _classify(img: np.ndarray) -> np.ndarray:
    from fearl.envs import playground as pg

    out = np.full(img.shape[:2], _OTHER, dtype=np.int8)
    x = img.astype(np.int16)
    for cls, rgb in ((_BG, pg.BG), (_WALL, pg.WALL), (_OBSTACLE, pg.OBSTACLE), (_AGENT, pg.AGENT_RGB)):
        out[np.all(np.abs(x - np.asarray(rgb, dtype=np.int16)) <= _COLOUR_TOL, axis=-1)] = cls
    return out


def _pixel_rects(mask: np.ndarray, sx: float, sy: float, arena: float) -> np.ndarray:
    """World rectangles covering ``mask``'s pixel squares widened by half a pixel (+ 0.5 px for
    round-off): runs along each row, merged down the rows while identical."""
    rows = []
    for r in range(mask.shape[0]):
        c = np.flatnonzero(np.diff(np.concatenate([[0], mask[r].astype(np.int8), [0]])))
        rows.append([(int(a), int(b)) for a, b in zip(c[0::2], c[1::2])])
    rects = []
    open_: dict[tuple[int, int], int] = {}  # run -> first row
    for r in range(mask.shape[0] + 1):
        runs = set(rows[r]) if r < mask.shape[0] else set()
        for run in [k for k in open_ if k not in runs]:
            rects.append((run[0], run[1], open_.pop(run), r))
        for run in runs:
            open_.setdefault(run, r)
    out = np.array([[c0 * sx - 0.5 * sx - 0.5, arena - r1 * sy - 0.5 * sy - 0.5,
                     c1 * sx + 0.5 * sx + 0.5, arena - r0 * sy + 0.5 * sy + 0.5] for c0, c1, r0, r1 in rects],
                   dtype=np.float64).reshape(-1, 4)
    return out


def _disc_centres(mask: np.ndarray, sx: float, sy: float, arena: float, min_pixels: int = 12) -> np.ndarray:
    from scipy import ndimage

    filled = ndimage.binary_fill_holes(mask)
    lab, n = ndimage.label(filled)
    out = []
    for k in range(1, n + 1):
        rr, cc = np.nonzero(lab == k)
        if rr.size < min_pixels:
            continue
        out.append(((cc.mean() + 0.5) * sx, arena - (rr.mean() + 0.5) * sy))
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)
