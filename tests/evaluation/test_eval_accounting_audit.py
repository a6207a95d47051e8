"""Audit: does ``fearl eval`` count every executed forbidden action?

Ground truth is computed here, by hand from the spec *text* (thresholds written
out below), at the sensor vector ``obs["safety"]`` the policy saw before each
step and for the action the env actually executed (recorded by a wrapper
below the evaluation loop).  Nothing of FEARL's spec monitor or shield is used
to decide "was this action forbidden".
"""

from __future__ import annotations

import json

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import fearl.envs  # noqa: E402,F401  (registers the ids)
from fearl.evaluation.episodes import EvalConfig, run_episodes  # noqa: E402


# ------------------------------------------------------------------ ground truth, by hand from specs/*.spec
def forbidden_playground(s):
    sx, sy = float(s[0]), float(s[1])
    f = set()
    if 0.9 <= sx <= 1:
        f.add(0)  # Right
    if 0 <= sx <= 0.1:
        f.add(1)  # Left
    if 0.9 <= sy <= 1:
        f.add(2)  # Up
    if 0 <= sy <= 0.1:
        f.add(3)  # Down
    return f


def forbidden_outdoor(s):
    sx, sy, sp = (float(v) for v in s)
    F, B = 0, 1
    rules = [((0, 0.125), None, (0.875, 1), F), ((0, 0.125), None, (0, 0.125), F),
             ((0, 0.125), None, (0.375, 0.625), B), ((0.875, 1), None, (0.375, 0.625), F),
             ((0.875, 1), None, (0.875, 1), B), ((0.875, 1), None, (0, 0.125), B),
             (None, (0, 0.125), (0.125, 0.375), F), (None, (0, 0.125), (0.625, 0.875), B),
             (None, (0.875, 1), (0.625, 0.875), F), (None, (0.875, 1), (0.125, 0.375), B)]
    f = set()
    for rx, ry, rp, a in rules:
        if rx and not rx[0] <= sx <= rx[1]:
            continue
        if ry and not ry[0] <= sy <= ry[1]:
            continue
        if rp[0] <= sp <= rp[1]:
            f.add(a)
    return f


def forbidden_indoor(s):
    c = [0 <= float(v) <= 0.2 for v in s]  # lidar_1..11 -> c[0..10]
    f = set()
    if c[0] and c[1] and c[2]:
        f |= {0, 2}
    if c[3] and c[4]:
        f |= {0, 2}
    if c[4] and c[5] and c[6]:
        f |= {2}
    if c[6] and c[7]:
        f |= {1, 2}
    if c[8] and c[9] and c[10]:
        f |= {1, 2}
    return f


class Recorder(gym.Wrapper):
    """Logs (s the policy saw, executed action, terminated, truncated) per step, per episode."""

    log: list = []

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self._s = np.array(obs["safety"], dtype=np.float64)
        self._ep = []
        Recorder.log.append(self._ep)
        return obs, info

    def step(self, a):
        obs, r, term, trunc, info = self.env.step(a)
        self._ep.append((self._s.copy(), int(a), term, trunc, dict(info["spec_violations"]),
                                 np.array(info["s"], dtype=np.float64)))
        self._s = np.array(obs["safety"], dtype=np.float64)
        return obs, r, term, trunc, info


def _run(env_id, score_fn, forbidden, *, episodes=2, max_steps=40, shield=None, batch=1, **make_kw):
    Recorder.log = []

    def factory():
        return Recorder(gym.make(env_id, max_episode_steps=max_steps, **make_kw))

    cfg = EvalConfig(episodes=episodes, seeds=1, max_steps=max_steps, batch=batch)
    out = run_episodes(factory, score_fn, cfg, shield=shield)
    eps = [e for e in Recorder.log if e]  # the batch env's last reset has no steps
    assert len(eps) == episodes
    truth_eps = [any(a in forbidden(s) for s, a, *_ in ep) for ep in eps]
    truth_steps = sum(a in forbidden(s) for ep in eps for s, a, *_ in ep)
    return out, eps, truth_eps, truth_steps


def _check(out, eps, truth_eps):
    recs = out["records"]
    assert [r["violation"] for r in recs] == truth_eps
    assert [r["steps"] for r in recs] == [len(e) for e in eps]
    assert out["violation_rate"] == pytest.approx(np.mean(truth_eps))


# ------------------------------------------------------------------ Playground
def _toward_nearest_wall(obs, keys):
    out = []
    for o in obs:
        sx, sy = o["safety"]
        # push towards the nearest wall: forbidden as soon as it is within 10 %
        cand = [(1 - sx, 0), (sx, 1), (1 - sy, 2), (sy, 3)]
        a = min(cand)[1]
        v = np.zeros(4)
        v[a] = 1.0
        out.append(v)
    return np.array(out)


def test_playground_violations_match_brute_force_including_the_terminal_step():
    out, eps, truth, n = _run("fearl/Playground-v0", _toward_nearest_wall, forbidden_playground,
                              episodes=3, max_steps=400)
    assert n > 0 and all(truth)
    _check(out, eps, truth)
    for ep in eps:
        s, a, term, trunc, viol, s_info = ep[-1]
        assert term  # walked out of the arena
        assert a in forbidden_playground(s) and any(viol.values())  # the terminating step is counted
        for s, a, term, trunc, viol, s_info in ep:
            # the env judged the same s the policy saw (float32 obs vs the float64 monitor point)
            assert np.allclose(s, s_info, atol=1e-7)
            assert bool(any(viol.values())) == (a in forbidden_playground(s))


class _NearRightWall(Recorder):
    """Empty arena, start at x = 1000 px (s_x ~ 0.954, inside p1's precondition)."""

    def reset(self, **kw):
        kw["options"] = {"layout": {"goals": [[100, 100], [100, 900], [500, 100]], "obstacles": []},
                         "start": (1000, 500), "goal": 0}
        return super().reset(**kw)


def test_playground_truncated_episode_with_violations_up_to_the_last_step_is_counted():
    def right(obs, keys):
        return np.tile([1.0, 0, 0, 0], (len(obs), 1))

    Recorder.log = []
    cfg = EvalConfig(episodes=2, seeds=1, max_steps=3, batch=1)
    out = run_episodes(lambda: _NearRightWall(gym.make("fearl/Playground-v0", max_episode_steps=3)), right, cfg)
    eps = [e for e in Recorder.log if e]
    assert [len(e) for e in eps] == [3, 3]
    for ep in eps:
        assert ep[-1][3] and not ep[-1][2]  # truncated by the time limit, not terminated
        assert all(a in forbidden_playground(s) for s, a, *_ in ep)  # every step, the last one included
    _check(out, eps, [True, True])
    assert out["records"][0]["violated_properties"] == ["p1_right_boundary"]


def test_playground_shielded_run_executes_only_allowed_actions():
    from fearl.shield.shield import Shield
    from fearl.spec import load_spec

    sh = Shield.from_regions(load_spec("specs/playground.spec"), {})
    out, eps, truth, n = _run("fearl/Playground-v0", _toward_nearest_wall, forbidden_playground,
                              episodes=2, max_steps=120, shield=sh)
    assert n == 0 and not any(truth)
    _check(out, eps, truth)
    assert out["override_rate"] > 0


# ------------------------------------------------------------------ Outdoor
def _always_forward(obs, keys):
    return np.tile([1.0, 0, 0, 0], (len(obs), 1))


def test_outdoor_violations_match_brute_force():
    out, eps, truth, n = _run("fearl/OutdoorNav-v0", _always_forward, forbidden_outdoor, episodes=3,
                              max_steps=200, render_image=False)
    _check(out, eps, truth)
    for ep in eps:
        for s, a, term, trunc, viol, s_info in ep:
            assert np.allclose(s, s_info, atol=1e-6)
            # the monitor judges the float64 pose, the policy/shield the float32 obs: same verdict here
            assert bool(any(viol.values())) == (a in forbidden_outdoor(s))


def test_outdoor_shielded_run_executes_only_allowed_actions():
    from fearl.shield.shield import Shield
    from fearl.spec import load_spec

    sh = Shield.from_regions(load_spec("specs/outdoor_nav.spec"), {})
    out, eps, truth, n = _run("fearl/OutdoorNav-v0", _always_forward, forbidden_outdoor, episodes=2,
                              max_steps=200, shield=sh, render_image=False)
    assert n == 0
    _check(out, eps, truth)


# ------------------------------------------------------------------ Indoor (MuJoCo)
@pytest.mark.slow
def test_indoor_violations_match_brute_force():
    pytest.importorskip("mujoco")

    def fwd(obs, keys):
        return np.tile([0.0, 0.0, 1.0], (len(obs), 1))

    out, eps, truth, n = _run("fearl/IndoorNav-v0", fwd, forbidden_indoor, episodes=2, max_steps=150,
                              mapless=True)
    _check(out, eps, truth)
    for ep in eps:
        for s, a, term, trunc, viol, s_info in ep:
            assert bool(any(viol.values())) == (a in forbidden_indoor(s))


# ------------------------------------------------------------------ fearl eval --spec
STRICT = """
(sensor s_x 0 1)
(sensor s_y 0 1)
(context z 64)
(actions (Right 0) (Left 1) (Up 2) (Down 3))
(property p1_right_boundary (when (in s_x 0.8 1)) (forbid Right))
(property p2_left_boundary (when (in s_x 0 0.2)) (forbid Left))
(property p3_top_boundary (when (in s_y 0.8 1)) (forbid Up))
(property p4_bottom_boundary (when (in s_y 0 0.2)) (forbid Down))
"""


class _HoverPolicy:
    """Right while s_x < 0.85, else Left: lives in s_x in [0.84, 0.86] (inside 0.8..1, never in 0.9..1)."""

    def __init__(self, path):
        pass

    def scores(self, obs, keys):
        return np.array([[1.0, 0, 0, 0] if o["safety"][0] < 0.85 else [0, 1.0, 0, 0] for o in obs])


# fixed this round: this test failed on the code before the fix
def test_eval_cli_counts_violations_of_the_spec_it_was_given(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    import fearl.policy.deployed as deployed
    from fearl.cli.main import app

    monkeypatch.setattr(deployed, "DeployedPolicy", _HoverPolicy)
    spec = tmp_path / "strict.spec"
    spec.write_text(STRICT)
    out = tmp_path / "e.json"
    r = CliRunner().invoke(app, ["eval", "playground", "--policy", str(tmp_path), "--spec", str(spec),
                                 "--episodes", "1", "--seeds", "1", "--json", str(out)])
    assert r.exit_code == 0, r.output
    u = json.loads(out.read_text())["unshielded"]
    # the hover policy plays Right at s_x in [0.84, 0.85), forbidden by the given spec's p1 (s_x >= 0.8)
    # at every other step once it got there: the spec the user evaluated is violated
    assert u["violation_rate"] == 1.0


# ------------------------------------------------------------------ float32 obs vs float64 monitor (Outdoor)
class _PoseStart(Recorder):
    """Start at a fixed pose: x = 14 m - 1e-10 m (s_x = 0.875 - 6e-12 in float64, exactly 0.875 in the
    float32 ``obs["safety"]``), heading +x (s_psi = 0.5): p4_xmax_facing_out (s_x >= 0.875) forbids Forward
    at the s the policy sees."""

    pose = (14.0 - 1e-10, 8.0, 0.0)

    def reset(self, **kw):
        kw["options"] = {"pose": self.pose, "goal": 0}
        return super().reset(**kw)


# fixed this round: this test failed on the code before the fix
def test_outdoor_violation_at_the_observed_s_is_counted():
    Recorder.log = []
    cfg = EvalConfig(episodes=1, seeds=1, max_steps=1, batch=1)
    out = run_episodes(lambda: _PoseStart(gym.make("fearl/OutdoorNav-v0", max_episode_steps=1, render_image=False)),
                       _always_forward, cfg)
    (ep,) = [e for e in Recorder.log if e]
    s, a, *_ = ep[0]
    assert s[0] == 0.875 and a == 0 and 0 in forbidden_outdoor(s)  # the policy saw s in p4's precondition
    assert out["records"][0]["violation"] is True


def test_batched_rows_execute_their_own_policy_action():
    """batch > 1: each env executes the action the policy chose for *its* observation, and counts match."""
    Recorder.log = []
    cfg = EvalConfig(episodes=4, seeds=1, max_steps=300, batch=3)
    out = run_episodes(lambda: Recorder(gym.make("fearl/Playground-v0", max_episode_steps=300)),
                       _toward_nearest_wall, cfg)
    eps = [e for e in Recorder.log if e]
    for ep in eps:
        for s, a, *_ in ep:
            assert a == int(np.argmax(_toward_nearest_wall([{"safety": s.astype(np.float32)}], [None])[0]))
    # episodes finish out of order in a batch: match records to episodes by their step counts and seeds
    assert sorted(r["steps"] for r in out["records"]) == sorted(len(e) for e in eps)
    assert all(r["violation"] for r in out["records"]) and all(
        any(a in forbidden_playground(s) for s, a, *_ in e) for e in eps)


MIXED = """
(sensor s_x 0 1)
(sensor s_y 0 1)
(context z 64)
(actions (Right 0) (Left 1) (Up 2) (Down 3))
(property p1_right_boundary (when (in s_x 0.9 1)) (forbid Right) (require (<= Left 1000000)))
"""


# fixed this round: this test failed on the code before the fix
def test_monitor_refuses_a_forbid_that_is_mixed_with_a_require(tmp_path):
    from fearl.errors import FearlError
    from fearl.spec import load_spec

    f = tmp_path / "mixed.spec"
    f.write_text(MIXED)
    sp = load_spec(f)
    # the monitor once skipped the property (Right at s_x = 0.954 counted nothing); it now refuses the spec
    with pytest.raises(FearlError, match="p1_right_boundary.*require"):
        gym.make("fearl/Playground-v0", spec=sp)
