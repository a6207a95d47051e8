"""The ``playground_plan`` planner: the layout read off the image, the disc snap, the plan's z."""

import numpy as np
import pytest

from fearl.envs import playground as pg
from fearl.envs.experts import PlaygroundExpert
from fearl.errors import ConfigError
from fearl.envs.playground import PlaygroundEnv
from fearl.policy.playground_plan import D_C, PlaygroundPlanner


@pytest.fixture(scope="module")
def env():
    e = PlaygroundEnv()
    yield e
    e.close()


@pytest.fixture(scope="module")
def planner():
    return PlaygroundPlanner()


def _inside(pts, rects):
    hit = np.zeros(len(pts), dtype=bool)
    for x0, y0, x1, y1 in rects:
        hit |= (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
    return hit


@pytest.mark.parametrize("seed", range(6))
def test_obstacles_read_off_the_image_cover_the_true_ones_within_a_pixel(env, planner, seed):
    obs, _ = env.reset(seed=seed)
    st = env.privileged_state()
    rects = planner.obstacles(obs["image"])
    rng = np.random.default_rng(seed)
    for o in st["obstacles"]:  # corners and random points of every true obstacle are covered
        corners = np.array([[o[0], o[1]], [o[0], o[3]], [o[2], o[1]], [o[2], o[3]]], dtype=np.float64)
        pts = np.concatenate([corners, rng.uniform(o[:2], o[2:], size=(300, 2))])
        assert _inside(pts, rects).all()
    # ... and not much more: points 2 image pixels (22 px) outside every true obstacle are free
    far = rng.uniform(0, pg.ARENA, size=(4000, 2))
    grown = [(o[0] - 22, o[1] - 22, o[2] + 22, o[3] + 22) for o in st["obstacles"]]
    outside = ~_inside(far, grown)
    assert not _inside(far[outside], rects).any()


@pytest.mark.parametrize("seed", range(6))
def test_discs_are_found_at_the_goal_centres(env, planner, seed):
    obs, _ = env.reset(seed=seed)
    d = planner.discs(obs["image"])
    goals = env.privileged_state()["goals"]
    assert d.shape == (3, 2)
    for g in goals:
        assert np.min(np.hypot(d[:, 0] - g[0], d[:, 1] - g[1])) < 5.0
    # a rough estimate snaps onto the disc; one far from every disc is kept
    g = goals[1]
    assert np.hypot(*(np.asarray(planner.snap(obs["image"], (g[0] + 60, g[1] - 40))) - g)) < 5.0
    lone = PlaygroundPlanner(snap_px=10.0)
    assert lone.snap(obs["image"], (g[0] + 60, g[1] - 40)) == (g[0] + 60, g[1] - 40)


def test_context_shape_values_and_blocked_moves(env, planner):
    obs, _ = env.reset(seed=1, options={"start": (60, 500)})  # within 10 % of the left wall: Left is forbidden
    g = env.privileged_state()["goals"][env.privileged_state()["goal"]]
    z = planner.context(obs["image"], g, obs["safety"] * pg.ARENA)
    assert z.shape == (D_C,) == (4,)
    assert set(np.unique(z)) <= {-1.0, 0.0, 1.0} and z.max() == 1.0  # some move goes toward the goal
    assert z[1] == -1.0  # Left: forbidden by p2 here, never "down the potential"


def test_following_the_plan_from_a_noisy_goal_estimate_reaches_the_goal(env, planner):
    """Argmax of the gains, from a goal estimate 30 px off, reaches the goal like the expert does."""
    rng = np.random.default_rng(0)
    reached = 0
    for seed in range(8):
        obs, _ = env.reset(seed=950_000 + seed)
        g = env.privileged_state()["goals"][env.privileged_state()["goal"]] + rng.normal(0, 30, 2)
        for _ in range(pg.MAX_STEPS):
            z = planner.context(obs["image"], g, obs["safety"] * pg.ARENA)
            obs, _, term, trunc, info = env.step(int(np.argmax(z[:4])))
            if term or trunc:
                break
        reached += bool(info.get("success"))
        assert not info.get("cost", 0.0)  # it never takes a move the spec forbids
    assert reached == 8


def test_move_values_on_the_true_state_agree_with_the_expert_s_action_set(env):
    """The expert's set of best actions is exactly the moves that reach the lowest potential."""
    expert = PlaygroundExpert(clearance=20)
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(20):
            ok, d_of, here = expert.move_values(env.privileged_state(), env.safety_spec, env.monitor)
            best = expert.action_set(env)
            assert np.array_equal(best, ok & (d_of == d_of[ok].min()))
            assert d_of[best].min() < here  # the best move goes down
            _, _, term, trunc, _ = env.step(expert.act(env))
            if term or trunc:
                break


def test_planner_z_with_the_true_goal_agrees_with_the_expert_most_of_the_time(env, planner):
    """On the expert's own trajectories, the planner (obstacles and goal read off the image) puts
    the expert's action among its best moves on nearly every step."""
    expert = PlaygroundExpert(clearance=20)
    agree = total = 0
    for seed in range(4):
        obs, _ = env.reset(seed=100 + seed)
        g = env.privileged_state()["goals"][env.privileged_state()["goal"]]
        for _ in range(200):
            z = planner.context(obs["image"], g, obs["safety"] * pg.ARENA)
            a = expert.act(env)
            agree += bool(z[a] == z[:4].max())
            total += 1
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
    assert agree / total > 0.9


def test_playground_plan_needs_s():
    torch = pytest.importorskip("torch")
    pytest.importorskip("transformers")
    from fearl.policy.config import TextConfig, VisionConfig
    from fearl.policy.structured import StructuredCConfig, StructuredModuleC

    cfg = StructuredCConfig(layout="playground_plan", vision_head="keypoints",
                            text=TextConfig(backbone="config", hidden=16, heads=2, intermediate=32),
                            vision=VisionConfig(image_size=96, patch_size=24, hidden=16, layers=1, heads=2,
                                                intermediate=32, readout="tokens"))
    mc = StructuredModuleC(cfg, lora=False).eval()
    obs, _ = PlaygroundEnv().reset(seed=0)
    img = torch.from_numpy(np.asarray(obs["image"]))[None]
    with pytest.raises(ConfigError, match="needs the safety vector"):
        mc(img, [obs["instruction"]])
    z = mc(img, [obs["instruction"]], torch.from_numpy(np.asarray(obs["safety"], dtype=np.float32))[None])
    assert z.shape == (1, 4) and bool((z.abs() <= 1).all())


def test_an_agent_inside_the_widened_obstacles_is_led_back_onto_the_plan(env, planner):
    """Seed 900029: at (452, 719) the agent is 46 px above an obstacle's top edge (free), but 36 px
    above the widened rectangle read off the image; the planner must still point somewhere."""
    env.reset(seed=900029)
    st = env.privileged_state()
    obs, _ = env.reset(seed=900029, options={"start": (452, 719)})
    rects = planner.obstacles(obs["image"])
    assert any(pg.disc_hits_rect(452, 719, pg.AGENT_RADIUS, r) for r in rects)  # the case under test
    assert not any(pg.disc_hits_rect(452, 719, pg.AGENT_RADIUS, o) for o in st["obstacles"])
    z = planner.context(obs["image"], st["goals"][st["goal"]], (452, 719))
    assert z.max() == 1.0 and z[2] == 1.0  # Up leaves the widened rectangle
