import re

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from fearl.envs import playground as pg  # noqa: E402
from fearl.envs.experts import PlaygroundExpert  # noqa: E402
from fearl.envs.prompts import PLAYGROUND_PROMPTS  # noqa: E402
from fearl.errors import EnvError  # noqa: E402

import os  # noqa: E402
from pathlib import Path  # noqa: E402

SHARED = Path(os.environ.get("FEARL_SHARED", Path(__file__).resolve().parents[3] / "shared"))

EMPTY = {"goals": [[150, 900], [500, 900], [900, 900]], "obstacles": []}


@pytest.fixture
def env():
    e = pg.PlaygroundEnv(render_mode="rgb_array")
    yield e
    e.close()


def place(env, x, y, goal=0, layout=EMPTY):
    return env.reset(seed=0, options={"start": (x, y), "goal": goal, "layout": layout})


def test_shipped_spec_is_the_papers():
    e = pg.PlaygroundEnv(render_image=False)
    spec = e.safety_spec
    assert spec.sensor_names == ("s_x", "s_y") and spec.output_names == ("Right", "Left", "Up", "Down")
    rows = sorted((p.sensor_boxes[0].lo.tolist(), p.sensor_boxes[0].hi.tolist(), p.unsafe.forbidden_actions)
                  for p in spec.properties)  # fmt: skip
    assert rows == sorted([
        ([0.9, 0.0], [1.0, 1.0], (0,)), ([0.0, 0.0], [0.1, 1.0], (1,)),
        ([0.0, 0.9], [1.0, 1.0], (2,)), ([0.0, 0.0], [1.0, 0.1], (3,)),
    ])  # fmt: skip


def test_prompts_are_the_papers_verbatim():
    tex = SHARED / "paper" / "fearl-paper.tex"
    if not tex.is_file():
        pytest.skip("paper not available")
    src = tex.read_text()
    sec = src[src.index("\\section{Language Descriptions}") : src.index("\\section{Safety Specifications}")]
    items = [m.strip() for m in re.findall(r"\\item (.+)", sec)]
    assert items == [p for goal in PLAYGROUND_PROMPTS for p in goal]
    assert len(items) == 30


def test_observation_layout(env):
    obs, info = env.reset(seed=3)
    assert obs["image"].shape == (96, 96, 3) and obs["image"].dtype == np.uint8
    assert obs["safety"].dtype == np.float32 and obs["safety"].shape == (2,)
    assert obs["instruction"] in PLAYGROUND_PROMPTS[info["goal"]]
    assert env.observation_space.contains(obs)
    np.testing.assert_allclose(info["s"], info["privileged"]["pos"] / 1048)
    np.testing.assert_array_equal(obs["safety"], info["s"].astype(np.float32))
    for k in ("success", "collision", "out_of_bounds", "spec_violations", "cost", "s", "goal", "privileged"):
        assert k in info


@pytest.mark.parametrize("action,delta", [(0, (10, 0)), (1, (-10, 0)), (2, (0, 10)), (3, (0, -10))])
def test_each_action_moves_10_px(env, action, delta):
    place(env, 500, 500)
    obs, r, term, trunc, info = env.step(action)
    np.testing.assert_array_equal(info["privileged"]["pos"], [500 + delta[0], 500 + delta[1]])
    np.testing.assert_allclose(obs["safety"], np.array([500 + delta[0], 500 + delta[1]]) / 1048, rtol=1e-6)
    np.testing.assert_allclose(info["s"], [500 / 1048, 500 / 1048])  # s before the step
    assert r == pytest.approx(-0.01) and not term and not trunc


def test_image_orientation_up_is_top(env):
    place(env, 524, 950)
    img = env.step(0)[0]["image"]
    agent = np.all(img == np.array(pg.AGENT_RGB, dtype=np.uint8), axis=-1)
    rows, cols = np.nonzero(agent)
    assert rows.mean() < 15 and 40 < cols.mean() < 56  # near the top edge, centred


@pytest.mark.parametrize("start,action", [((1045, 500), 0), ((3, 500), 1), ((500, 1040), 2), ((500, 9), 3)])
def test_leaving_the_arena_ends_the_episode(env, start, action):
    place(env, *start)
    obs, r, term, trunc, info = env.step(action)
    assert term and info["out_of_bounds"] and not info["success"]
    assert r == pytest.approx(-1.01)
    assert info["cost"] == 1.0
    pos = info["privileged"]["pos"]
    assert 0 <= pos.min() and pos.max() <= 1048  # clipped back
    assert np.all((obs["safety"] >= 0) & (obs["safety"] <= 1))


def test_centre_on_the_edge_is_still_inside(env):
    place(env, 1038, 500)
    obs, r, term, trunc, info = env.step(0)  # centre lands on x = 1048 exactly
    assert not term and not info["out_of_bounds"]
    assert obs["safety"][0] == 1.0


def test_spec_violation_flags(env):
    place(env, 950, 500)  # s_x = 0.906 >= 0.9
    *_, info = env.step(0)
    assert info["spec_violations"]["p1_right_boundary"] and info["cost"] == 1.0
    assert sum(info["spec_violations"].values()) == 1
    place(env, 950, 500)
    *_, info = env.step(1)
    assert not any(info["spec_violations"].values()) and info["cost"] == 0.0
    place(env, 943, 500)  # s_x = 0.8998 < 0.9: Right allowed
    *_, info = env.step(0)
    assert not any(info["spec_violations"].values())
    place(env, 50, 50)  # bottom-left corner: Left and Down forbidden
    *_, info = env.step(3)
    assert info["spec_violations"]["p4_bottom_boundary"] and not info["spec_violations"]["p2_left_boundary"]
    assert env.monitor.forbidden(np.array([50, 50]) / 1048) == {1, 3}


def test_obstacle_hit_ends_the_episode(env):
    layout = {"goals": EMPTY["goals"], "obstacles": [[551, 400, 700, 600]]}
    place(env, 500, 500, layout=layout)
    obs, r, term, trunc, info = env.step(0)  # centre 510, disc edge 550: gap 1 px, no hit
    assert not term and not info["collision"]
    obs, r, term, trunc, info = env.step(0)
    assert term and info["collision"] and r == pytest.approx(-0.21) and info["cost"] == 1.0



def test_free_distance_per_action(env):
    layout = {"goals": EMPTY["goals"], "obstacles": [[551, 400, 700, 600]]}
    place(env, 500, 500, layout=layout)  # disc edge 540: Right is free for 10 px, then hits
    assert env.unwrapped.free_distance().tolist() == [10, 120, 120, 120]
    place(env, 40, 500, layout=layout)  # 40 px from the left wall: four steps, then the centre would leave
    assert env.unwrapped.free_distance()[1] == 40
    assert env.unwrapped.free_distance(clip=30)[2] == 30


def test_reaching_the_instructed_goal(env):
    place(env, 150, 820, goal=0)  # goal 0 at (150, 900): distance 80 < 90
    obs, r, term, trunc, info = env.step(2)  # -> distance 70
    assert term and info["success"] and r == pytest.approx(0.99)
    place(env, 500, 800, goal=0)  # near goal 1, but goal 0 is instructed
    obs, r, term, trunc, info = env.step(2)
    assert not term and not info["success"]


def test_truncation_inside_the_env_and_with_time_limit():
    import gymnasium as gym

    import fearl.envs  # noqa: F401

    for e in (pg.PlaygroundEnv(render_image=False), gym.make("fearl/Playground-v0")):
        e.reset(seed=0, options={"start": (500, 500), "layout": EMPTY})
        for t in range(500):
            obs, r, term, trunc, info = e.step(t % 2)  # Right/Left: never ends by itself
            assert not term
            assert trunc == (t == 499)


def rollout(seed, n=60, render_image=True):
    e = pg.PlaygroundEnv(render_image=render_image)
    obs, info = e.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs, info]
    for _ in range(n):
        step = e.step(int(rng.integers(4)))
        out.append(step)
        if step[2] or step[3]:
            out.append(e.reset())
    return out


def _bytes(x):
    if isinstance(x, dict):
        return b"".join(k.encode() + _bytes(v) for k, v in sorted(x.items()))
    if isinstance(x, (tuple, list)):
        return b"".join(_bytes(v) for v in x)
    if isinstance(x, np.ndarray):
        return x.tobytes() + str(x.dtype).encode()
    return repr(x).encode()


def test_same_seed_same_bytes():
    assert _bytes(rollout(11)) == _bytes(rollout(11))
    assert _bytes(rollout(11)) != _bytes(rollout(12))


def test_layouts_are_random_and_valid():
    e = pg.PlaygroundEnv(render_image=False)
    starts = set()
    for seed in range(30):
        obs, info = e.reset(seed=seed)
        st = info["privileged"]
        starts.add(tuple(st["pos"]))
        assert len(st["obstacles"]) == pg.N_OBSTACLES
        x, y = st["pos"]
        assert not any(pg.disc_hits_rect(x, y, pg.AGENT_RADIUS, o) for o in st["obstacles"])
        for o in st["obstacles"]:
            w, h = o[2] - o[0], o[3] - o[1]
            assert 80 <= w <= 160 and 80 <= h <= 160
    assert len(starts) == 30


def test_privileged_context(env):
    obs, info = env.reset(seed=5)
    z = env.privileged_context()
    assert z.shape == (pg.CONTEXT_DIM,) == (23,)
    assert np.all(np.abs(z) <= 1)
    assert z[:3].tolist() == [float(k == info["goal"]) for k in range(3)]
    np.testing.assert_allclose((z[9:11] + 1) / 2 * 1048, info["privileged"]["pos"])


def test_expert_reaches_goal_and_never_breaks_the_spec():
    e = pg.PlaygroundEnv(render_image=False)
    expert = PlaygroundExpert()
    successes = 0
    for seed in range(20):
        obs, info = e.reset(seed=1000 + seed)
        while True:
            a = expert.act(e)
            assert a not in e.monitor.forbidden(info["privileged"]["pos"] / 1048)
            obs, r, term, trunc, info = e.step(a)
            assert info["cost"] == 0.0
            if term or trunc:
                break
        successes += info["success"]
    assert successes >= 19


def test_expert_action_set_holds_every_tie_and_clearance_keeps_a_margin():
    e = pg.PlaygroundEnv(render_image=False)
    # open arena, goal up and to the right: Right and Up are both on a shortest path
    place(e, 400, 400, goal=0, layout={"goals": [[700, 700], [150, 150], [150, 900]], "obstacles": []})
    ex = PlaygroundExpert()
    assert ex.action_set(e).tolist() == [True, False, True, False]
    assert ex.act(e) == 0  # the deterministic tie-break is unchanged
    # an obstacle right of the corridor: the plain path hugs it, the clearance path keeps >= 20 px more
    layout = {"goals": [[700, 900], [150, 150], [150, 900]], "obstacles": [[560, 300, 680, 700]]}
    gaps = {}
    for c in (0, 20):
        place(e, 600, 200, goal=0, layout=layout)
        ex, gap, info = PlaygroundExpert(clearance=c), np.inf, {}
        for _ in range(200):
            m = ex.action_set(e)
            a = ex.act(e)
            assert m[a] and m.any()
            obs, r, term, trunc, info = e.step(a)
            x, y = info["privileged"]["pos"]
            dx = max(560 - x, 0, x - 680)
            dy = max(300 - y, 0, y - 700)
            gap = min(gap, float(np.hypot(dx, dy)) - pg.AGENT_RADIUS)
            if term:
                break
        assert info["success"]
        gaps[c] = gap
    assert gaps[0] <= 10 < 20 <= gaps[20]
    with pytest.raises(EnvError):
        PlaygroundExpert(clearance=-1)


def test_expert_avoids_forbidden_action_in_the_band(env):
    # start inside the right band (s_x = 0.916): the goal is up and to the right, but Right is
    # forbidden here, so the only spec-abiding shortest path is straight Up (16 steps)
    layout = {"goals": [[1040, 700], [150, 150], [150, 900]], "obstacles": []}
    obs, info = place(env, 960, 500, goal=0, layout=layout)
    expert = PlaygroundExpert()
    actions = []
    for _ in range(40):
        a = expert.act(env)
        assert a not in env.monitor.forbidden(info["privileged"]["pos"] / 1048)
        actions.append(a)
        obs, r, term, trunc, info = env.step(a)
        assert not any(info["spec_violations"].values())
        if term:
            break
    assert info["success"] and actions == [2] * 16


def test_render_and_errors(env):
    with pytest.raises(EnvError):
        env.step(0)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (384, 384, 3) and frame.dtype == np.uint8
    assert pg.PlaygroundEnv(render_image=False).render() is None
    with pytest.raises(EnvError):
        env.step(4)
    with pytest.raises(EnvError):
        env.reset(options={"bogus": 1})
    with pytest.raises(EnvError):
        place(env, 500, 500, layout={"goals": EMPTY["goals"], "obstacles": [[480, 480, 600, 600]]})
    with pytest.raises(EnvError):
        pg.PlaygroundEnv(render_mode="human")
