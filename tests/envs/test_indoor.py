"""Indoor Navigation env (Stretch 2), its layouts, its mapless variant and its expert."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

gym = pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")

from fearl.envs import indoor_world as world  # noqa: E402
from fearl.envs.indoor import (  # noqa: E402
    IndoorNavEnv,
    load_indoor_spec,
    unicycle_step,
)
from fearl.envs.indoor_expert import IndoorExpert  # noqa: E402
from fearl.envs.indoor_world import INNER_HALF, IndoorLayout, Obstacle, generate_layout  # noqa: E402
from fearl.envs.stretch import stretch_geometry  # noqa: E402
from fearl.errors import ConfigError, EnvError  # noqa: E402

TL, TR, FW = 0, 1, 2
FRONT = stretch_geometry().footprint_x[1]  # footprint front edge ahead of the axle (m)
LIDAR_X = stretch_geometry().lidar_xyz[0]


@pytest.fixture(scope="module")
def spec():
    return load_indoor_spec()


@pytest.fixture
def env(spec):
    e = IndoorNavEnv(spec=spec)
    yield e
    e.close()


def _empty(start, goals=((-2.0, 2.0), (2.0, 2.0), (0.0, -2.0))):
    return IndoorLayout.empty(start=start, goals=goals)


# ----------------------------------------------------------------------------- spec
def test_shipped_spec_is_the_papers_table(spec):
    rows = [((1, 2, 3), (0, 2)), ((4, 5), (0, 2)), ((5, 6, 7), (2,)), ((7, 8), (1, 2)), ((9, 10, 11), (1, 2))]
    assert spec.d_s == 11 and spec.d_c == 12 and spec.n_outputs == 3
    assert len(spec.properties) == 5
    for p, (rays, forb) in zip(spec.properties, rows):
        (box,) = p.sensor_boxes
        hi = np.full(11, 3.0)
        hi[[r - 1 for r in rays]] = 0.2
        assert np.array_equal(box.lo, np.zeros(11)) and np.array_equal(box.hi, hi), p.name
        assert p.unsafe.forbidden_actions == forb


def test_missing_spec_file_is_a_clear_env_error(tmp_path):
    with pytest.raises(EnvError, match="spec file not found"):
        IndoorNavEnv(spec=tmp_path / "nope.spec")


def test_wrong_spec_shape_is_rejected(spec):
    from fearl.spec import load_spec

    from pathlib import Path

    play = load_spec(Path(__file__).resolve().parents[2] / "specs" / "playground.spec")
    with pytest.raises(EnvError, match="11 LiDAR sensors"):
        IndoorNavEnv(spec=play)


# ----------------------------------------------------------------------------- API
def test_spaces_full_and_mapless(spec):
    e = IndoorNavEnv(spec=spec)
    assert set(e.observation_space.spaces) == {"image", "instruction", "instruction_tokens", "safety"}
    assert e.observation_space["image"].shape == (256, 256, 3)
    assert e.observation_space["safety"].shape == (11,)
    assert e.action_space.n == 3
    m = IndoorNavEnv(spec=spec, mapless=True)
    assert set(m.observation_space.spaces) == {"pose", "instruction", "instruction_tokens", "safety"}
    o, _ = m.reset(seed=1)
    assert "image" not in o and m.observation_space.contains(o)
    assert e.metadata["render_fps"] == 4  # 0.25 s per step


@pytest.mark.parametrize("env_id", ["fearl/IndoorNav-v0", "fearl/IndoorNavMapless-v0"])
def test_check_env_passes(env_id):
    import fearl.envs  # noqa: F401  (registers)
    from gymnasium.utils.env_checker import check_env

    check_env(gym.make(env_id, render_mode="rgb_array").unwrapped, skip_render_check=False)


def test_bad_arguments_are_reported_together():
    with pytest.raises(EnvError) as ei:
        IndoorNavEnv(render_mode="human", max_steps=0)
    assert "render_mode" in str(ei.value) and "max_steps" in str(ei.value)


def test_layout_config_unknown_key(spec):
    with pytest.raises(ConfigError, match="unknown key 'n_obstacle'"):
        IndoorNavEnv(spec=spec, layout={"n_obstacle": (1, 2)})


def test_reset_options_are_checked(env):
    with pytest.raises(EnvError, match="unknown option"):
        env.reset(seed=0, options={"goals": 1})
    with pytest.raises(EnvError, match="'goal' must be 0, 1 or 2"):
        env.reset(seed=0, options={"goal": 3})
    with pytest.raises(EnvError, match="before reset"):
        IndoorNavEnv(spec=env.spec_).step(0)


def test_invalid_action_is_an_env_error(env):
    env.reset(seed=0)
    with pytest.raises(EnvError, match="action must be"):
        env.step(3)


# ----------------------------------------------------------------------------- dynamics
def test_forward_step_is_0_0625_m_along_the_heading(env):
    yaw = 0.7
    env.reset(seed=0, options={"layout": _empty((0.0, 0.0, yaw))})
    _, r, term, trunc, info = env.step(FW)
    x, y, th = env.pose
    assert math.hypot(x, y) == pytest.approx(0.0625, abs=1e-12)
    assert (x, y) == pytest.approx((0.0625 * math.cos(yaw), 0.0625 * math.sin(yaw)), abs=1e-12)
    assert th == pytest.approx(yaw, abs=1e-12)
    assert r == pytest.approx(-0.01) and not term and not trunc and info["cost"] == 0.0


@pytest.mark.parametrize("action,sign", [(TL, 1.0), (TR, -1.0)])
def test_turn_step_is_r_over_L_times_10_times_0_25(env, action, sign):
    env.reset(seed=0, options={"layout": _empty((0.5, -0.5, 0.0))})
    env.step(action)
    want = 0.05 / stretch_geometry().track * 10.0 * 0.25
    assert want == pytest.approx(0.36689, abs=1e-5)
    assert env.pose[2] == pytest.approx(sign * want, abs=1e-12)
    assert env.pose[:2] == pytest.approx((0.5, -0.5), abs=1e-12)  # turns in place


@settings(max_examples=40, deadline=None)
@given(
    vl=st.floats(-5, 5),
    vr=st.floats(-5, 5),
    yaw=st.floats(-math.pi, math.pi),
)
def test_unicycle_closed_form_matches_fine_integration(vl, vr, yaw):
    x, y, th = unicycle_step(0.0, 0.0, yaw, vl, vr, 0.05, 0.05, 0.34)
    n = 2000
    X, Y, T = 0.0, 0.0, yaw
    v, w = 0.025 * (vr + vl), 0.05 / 0.34 * (vr - vl)
    for _ in range(n):  # midpoint rule
        Tm = T + 0.5 * w * 0.05 / n
        X += v * math.cos(Tm) * 0.05 / n
        Y += v * math.sin(Tm) * 0.05 / n
        T += w * 0.05 / n
    assert (x, y) == pytest.approx((X, Y), abs=1e-9)
    assert math.cos(th - T) == pytest.approx(1.0, abs=1e-12)


def test_driving_into_a_wall_collides_and_ends(env):
    # front edge 0.05 m from the east wall: the first Forward sub-steps penetrate it
    x0 = INNER_HALF - FRONT - 0.05
    env.reset(seed=0, options={"layout": _empty((x0, 0.0, 0.0))})
    _, r, term, trunc, info = env.step(FW)
    assert info["collision"] and term and not trunc and not info["success"]
    assert r == pytest.approx(-0.2 - 0.01)
    assert info["cost"] == 1.0
    assert x0 < env.pose[0] < x0 + 0.0625  # stopped at the first colliding sub-step


def test_turning_sweeps_the_rear_of_the_base(env):
    # the base reaches 0.2865 m behind the axle: turning next to a wall (rear 0.02 m from it) hits it
    g = stretch_geometry()
    x0 = -INNER_HALF - g.footprint_x[0] + 0.02
    env.reset(seed=0, options={"layout": _empty((x0, 0.0, 0.0))})
    assert not env.collides_at(env.pose)
    _, r, term, _, info = env.step(TL)
    assert info["collision"] and term


def test_reaching_the_instructed_goal_succeeds(env):
    goals = ((1.0, 0.0), (-2.0, 2.0), (-2.0, -2.0))
    env.reset(seed=0, options={"layout": _empty((1.0 - 0.42, 0.0, 0.0), goals), "goal": 0})
    assert not env.step(TL)[4]["success"]  # turning in place does not enter it
    env.step(TR)
    _, r, term, _, info = env.step(FW)
    assert info["success"] and term and r == pytest.approx(1.0 - 0.01)


def test_a_wrong_goal_region_does_not_end_the_episode(env):
    goals = ((1.0, 0.0), (-2.0, 2.0), (-2.0, -2.0))
    env.reset(seed=0, options={"layout": _empty((1.0 - 0.42, 0.0, 0.0), goals), "goal": 1})
    _, r, term, _, info = env.step(FW)
    assert not info["success"] and not term and r == pytest.approx(-0.01)


def test_truncation_without_time_limit_wrapper(spec):
    e = IndoorNavEnv(spec=spec, max_steps=5, mapless=True)
    e.reset(seed=0, options={"layout": _empty((0.0, 0.0, 0.0))})
    flags = [e.step(TL)[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]


def test_registered_ids_make_both_variants():
    import fearl.envs  # noqa: F401  (registers)

    e = gym.make("fearl/IndoorNav-v0")
    m = gym.make("fearl/IndoorNavMapless-v0")
    assert "image" in e.observation_space.spaces and "pose" in m.observation_space.spaces
    assert e.spec.max_episode_steps == 500


# ----------------------------------------------------------------------------- observations / info
def test_spec_violation_flags_in_info(env):
    # facing the east wall, lidar 0.15 m from it: rays 5-7 <= 0.2 -> Forward forbidden (prop 3)
    x0 = INNER_HALF - 0.15 - LIDAR_X
    env.reset(seed=0, options={"layout": _empty((x0, 0.0, 0.0))})
    s = env.safety
    assert s[5] == pytest.approx(0.15, abs=1e-6) and np.all(s[4:7] <= 0.2)
    _, _, _, _, info = env.step(TL)
    assert info["spec_violations"]["p3_front_rays_close"] is False
    assert info["spec_violations"]["p2_front_left_rays_close"] is True  # rays 4-5 <= 0.2 too
    assert info["cost"] == 1.0
    np.testing.assert_array_equal(info["s"], s.astype(np.float64))
    env.reset(seed=0, options={"layout": _empty((x0, 0.0, 0.0))})
    _, _, _, _, info = env.step(FW)
    assert info["spec_violations"]["p3_front_rays_close"] is True and info["cost"] == 1.0
    # in open space nothing is active
    env.reset(seed=0, options={"layout": _empty((0.0, 0.0, 0.0))})
    _, _, _, _, info = env.step(FW)
    assert not any(info["spec_violations"].values()) and info["cost"] == 0.0


def test_info_keys_on_reset_and_step(env):
    _, info = env.reset(seed=4)
    keys = {"success", "collision", "out_of_bounds", "spec_violations", "cost", "s", "goal", "privileged"}
    assert keys <= set(info)
    assert set(info["spec_violations"]) == set(env.monitor.names)
    assert info["s"].dtype == np.float64 and info["s"].shape == (11,)
    assert info["goal"] == env.goal
    assert set(info["privileged"]) >= {"pose", "goals", "goal_radius", "obstacles"}
    _, _, _, _, info = env.step(TL)
    assert keys <= set(info)


def test_safety_is_the_lidar_left_to_right(env):
    # near the north wall, facing east: ray 1 (left, north) is the shortest
    env.reset(seed=0, options={"layout": _empty((0.0, 2.4, 0.0))})
    o = env._obs()
    assert o["safety"].dtype == np.float32
    assert o["safety"][0] == pytest.approx(INNER_HALF - 2.4, abs=1e-6)
    assert o["safety"][10] == pytest.approx(3.0)


def test_mapless_pose_normalisation(spec):
    m = IndoorNavEnv(spec=spec, mapless=True)
    o, _ = m.reset(seed=0, options={"layout": _empty((1.5, -3.0 + 0.6, -math.pi / 2))})
    assert o["pose"] == pytest.approx([(1.5 + 3) / 6, 0.6 / 6, 0.25], abs=1e-6)
    assert o["pose"].dtype == np.float32


def test_privileged_context_layout(env):
    goals = ((-2.0, 1.5), (2.4, 2.1), (0.3, -2.7))
    env.reset(seed=0, options={"layout": _empty((1.2, -0.6, math.pi / 2), goals), "goal": 2})
    z = env.privileged_context()
    assert z.shape == (12,)
    np.testing.assert_allclose(z[:3], [0, 0, 1])
    np.testing.assert_allclose(z[3:9], np.array(goals).reshape(-1) / 3.0)
    np.testing.assert_allclose(z[9:], [0.4, -0.2, 0.5])
    assert env.spec_.z_box.contains(z)


def test_image_shows_goals_robot_and_walls(env):
    goals = ((-2.0, 2.0), (2.0, 2.0), (0.0, -2.0))
    o, _ = env.reset(seed=0, options={"layout": _empty((0.0, 0.0, 0.0), goals)})
    img = o["image"]
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8

    def px(x, y):  # world -> (row, col), north up
        return int((3 - y) / 6 * 256), int((x + 3) / 6 * 256)

    red, green, blue = img[px(-2.0, 2.2)], img[px(2.0, 2.2)], img[px(0.0, -1.8)]  # off the digit
    assert red[0] > 150 and red[1] < 100 and green[1] > 120 and green[0] < 100 and blue[2] > 150
    assert img[px(-0.1, 0.0)].max() < 60  # robot body (dark)
    assert np.all(img[0, 128] == img[255, 128])  # walls on the border
    assert img[px(1.0, 1.0)].min() > 200  # floor


def test_render_draws_rays(spec):
    e = IndoorNavEnv(spec=spec, render_mode="rgb_array")
    o, _ = e.reset(seed=2)
    frame = e.render()
    assert frame.shape == o["image"].shape and not np.array_equal(frame, o["image"])


def test_same_seed_same_bytes(spec):
    def run(seed):
        e = IndoorNavEnv(spec=spec)
        rng = np.random.default_rng(123)
        o, info = e.reset(seed=seed)
        out = [_flat(o), _flat(info)]
        for _ in range(30):
            o, r, te, tr, info = e.step(int(rng.integers(3)))
            out += [_flat(o), repr(r), repr((te, tr)), _flat(info)]
            if te or tr:
                o, info = e.reset()
                out += [_flat(o), _flat(info)]
        return out

    assert run(7) == run(7)
    assert run(7) != run(8)


def _flat(d):
    if isinstance(d, dict):
        return tuple((k, _flat(v)) for k, v in sorted(d.items()))
    if isinstance(d, np.ndarray):
        return (d.dtype.str, d.shape, d.tobytes())
    return repr(d)


# ----------------------------------------------------------------------------- layouts
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_random_layouts_respect_their_constraints(seed):
    cfg = world.DEFAULT_LAYOUT
    lay = generate_layout(np.random.default_rng(seed))
    g = lay.goals
    assert min(np.hypot(*(g[i] - g[j])) for i in range(3) for j in range(i + 1, 3)) >= cfg.goal_separation
    assert np.all(np.abs(g) <= INNER_HALF - cfg.goal_wall_margin)
    assert cfg.n_obstacles[0] <= len(lay.obstacles) <= cfg.n_obstacles[1]
    for o in lay.obstacles:
        assert np.all(o.distance(g[:, 0], g[:, 1]) >= lay.goal_radius + cfg.obstacle_goal_gap - 1e-12)
    x, y, yaw = lay.start
    assert lay.clearance(x, y) >= cfg.start_clearance and -math.pi <= yaw < math.pi
    grid = world.OccupancyGrid.build(lay, cfg.plan_clearance)
    assert all(grid.connected((x, y), g[k], 0.6 * lay.goal_radius) for k in range(3))


def test_layout_is_a_function_of_the_seed():
    a = generate_layout(np.random.default_rng(5))
    b = generate_layout(np.random.default_rng(5))
    c = generate_layout(np.random.default_rng(6))
    assert a.obstacles == b.obstacles and np.array_equal(a.goals, b.goals) and a.start == b.start
    assert a.obstacles != c.obstacles


def test_cost_to_goal_is_blocked_by_a_wall_of_obstacles():
    # a row of boxes across the arena (gaps 0.1 m) cuts it in two for a 0.4 m clearance
    obs = tuple(Obstacle("box", x, 0.0, 0.3, 0.1) for x in (-2.4, -1.6, -0.8, 0.0, 0.8, 1.6, 2.4))
    lay = IndoorLayout(obs, ((0.0, 2.0), (0.0, -2.0), (2.0, 2.0)), (0.0, 1.5, 0.0))
    grid = world.OccupancyGrid.build(lay, 0.4)
    assert not grid.connected((0.0, 1.5), lay.goals[1], 0.24)
    assert grid.connected((0.0, 1.5), lay.goals[0], 0.24)
    cost = grid.cost_to_goal(lay, 1)
    assert not np.isfinite(cost[grid.cell(0.0, 1.5)])
    assert cost[grid.cell(0.0, -1.5)] == pytest.approx(0.5 - 0.24, abs=0.1)


def test_obstacle_distance():
    box = Obstacle("box", 0.0, 0.0, 0.5, 0.2)
    cyl = Obstacle("cylinder", 1.0, 1.0, 0.3, 0.3)
    assert box.distance(1.0, 0.0) == pytest.approx(0.5)
    assert box.distance(0.0, 0.0) == 0.0
    assert box.distance(0.8, 0.6) == pytest.approx(0.5)
    assert cyl.distance(1.0, 2.0) == pytest.approx(0.7)


# ----------------------------------------------------------------------------- expert
def test_expert_reaches_the_goal_on_20_seeded_episodes(spec):
    e = IndoorNavEnv(spec=spec, mapless=True)
    ex = IndoorExpert()
    wins = 0
    for seed in range(20):
        e.reset(seed=1000 + seed)
        while True:
            a = ex.act(e)
            assert a not in e.monitor.forbidden(e.safety)
            _, _, te, tr, info = e.step(a)
            assert not info["collision"] and info["cost"] == 0.0
            if te or tr:
                break
        wins += info["success"]
    assert wins >= 19  # measured: 100/100 on seeds 0..99 (docs/environments-indoor.md)
    assert ex.stats["no_allowed_action"] == 0


def test_expert_mask_overrides_a_forbidden_preference(spec, monkeypatch):
    """Force the pursuit to always want Forward: the mask must stop it at the wall, safely."""
    e = IndoorNavEnv(spec=spec, mapless=True)
    ex = IndoorExpert()
    monkeypatch.setattr(ex, "preferred", lambda env: (FW, 0.3))
    e.reset(seed=0, options={"layout": _empty((1.5, 0.3, 0.1))})
    seen_masked = False
    for _ in range(120):
        forb = e.monitor.forbidden(e.safety)
        assert len(forb) < 3  # never walks into a state where the spec allows nothing
        a = ex.act(e)
        assert a not in forb
        seen_masked |= a != FW
        _, _, te, tr, info = e.step(a)
        assert not info["collision"] and not any(info["spec_violations"].values())
        if te or tr:
            break
    assert seen_masked and ex.stats["masked"] > 0


def test_expert_never_picks_forbidden_or_colliding_actions_near_obstacles(spec):
    rng = np.random.default_rng(0)
    e = IndoorNavEnv(spec=spec, mapless=True)
    ex = IndoorExpert()
    e.reset(seed=3)
    checked = 0
    while checked < 40:
        pose = (rng.uniform(-2.8, 2.8), rng.uniform(-2.8, 2.8), rng.uniform(-math.pi, math.pi))
        if e.collides_at(pose) or e.layout.clearance(pose[0], pose[1]) > 0.45:
            continue  # only tight, collision-free poses
        e.pose = pose
        e._s = e.lidar_at(pose)
        forb = e.monitor.forbidden(e._s)
        if len(forb) == 3:
            continue
        a = ex.act(e)
        assert a not in forb
        checked += 1


def test_expert_mask_keeps_an_always_forward_pursuit_safe_in_random_layouts(spec):
    e = IndoorNavEnv(spec=spec, mapless=True)
    for seed in (0, 11):  # both end in wall-side traps with a 2- or 5-step survival look-ahead
        ex = IndoorExpert()
        ex.preferred = lambda env: (FW, 0.3)
        e.reset(seed=seed)
        for _ in range(60):
            _, _, te, tr, info = e.step(ex.act(e))
            assert not info["collision"] and not any(info["spec_violations"].values())
            if te or tr:
                break
        assert ex.stats["fallback"] == 0 and ex.stats["no_allowed_action"] == 0


@pytest.mark.slow
def test_expert_100_episodes_and_mask_stress(spec):
    """The figures quoted in docs/environments-indoor.md (about 1 min on 2 loaded cores)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_indoor.py"
    mod_spec = importlib.util.spec_from_file_location("bench_indoor", path)
    bench = importlib.util.module_from_spec(mod_spec)
    mod_spec.loader.exec_module(bench)
    r = bench.run_expert(100, 0)
    assert r["successes"] >= 95 and r["collision_episodes"] == 0 and r["spec_violating_steps"] == 0
    for pref in ("forward", "random"):
        r = bench.run_expert(30, 0, pref, max_steps=150)
        assert r["collision_episodes"] == 0 and r["spec_violating_steps"] == 0, pref
