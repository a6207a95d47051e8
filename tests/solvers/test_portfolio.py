"""The portfolio `exact`: the root MILP raced beside the branch and bound (fearl.solvers.portfolio)."""

import os
import time
from pathlib import Path

import numpy as np
import pytest

from fearl.box import Box
from fearl.nn.network import Network
from fearl.result import Status
from fearl.solvers import bab, milp
from fearl.solvers import bounds as bd
from fearl.solvers.configs import MilpConfig
from fearl.solvers.portfolio import MilpRace
from fearl.solvers.query import Query
from fearl.solvers.replay import replay
from fearl.spec.property import UnsafeSet

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="the race needs os.fork")

# no falsifier anywhere: the search proves or splits only
QUIET = {"root_pgd_starts": 0, "pgd_steps": 0, "falsify_every": 0, "samples_per_node": 0}


def _wide(seed, forbid):
    net = Network.random([6, 16, 16, 3], seed)
    return net, Query(Box(-np.ones(6), np.ones(6)), UnsafeSet.from_forbidden_actions(forbid, 3))


@pytest.mark.parametrize("seed", range(4))
def test_race_answers_what_the_milp_answers(seed):
    net, q = _wide(seed, [seed % 3])
    race = MilpRace(net, q, MilpConfig(), time.perf_counter() + 60)
    st, x, _, stats = race.poll(wait=60)
    assert st is milp.decide(net, q).status and st in (Status.HOLDS, Status.VIOLATED)
    if st is Status.VIOLATED:
        assert replay(net, q, x)[0] is not None
    assert not race.running and "milp_nodes" in stats


def test_cancel_kills_and_reaps_the_child():
    net = Network.random([27, 32, 32, 3], 0)
    q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
    race = MilpRace(net, q, MilpConfig(), None)
    pid = race.pid
    assert pid is not None and race.poll() is None
    race.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # already reaped: no zombie left behind
    assert race.pid is None and race.fd is None


@pytest.mark.parametrize("seed, forbid", [(0, [0]), (10, [1]), (14, [1])])  # searches of 15-22 levels
def test_stalled_search_takes_the_milp_answer(monkeypatch, seed, forbid):
    net, q = _wide(seed, forbid)
    slow = bd._margins_chunk

    def sleepy(*a, **k):  # a search that needs seconds per level (the MILP child is not slowed)
        time.sleep(0.5)
        return slow(*a, **k)

    monkeypatch.setattr(bd, "_margins_chunk", sleepy)
    want = milp.decide(net, q).status
    r = bab.decide(net, q, config=dict(QUIET, batch=1), deadline=time.perf_counter() + 20)
    assert r.status is want  # without the race: TIMEOUT (>= 15 levels of 0.5 s, batch 1)
    assert r.stats["winner"] == "milp" and r.stats["race_milp"] == want.value
    if want is Status.VIOLATED:
        assert q.unsafe.contains(net.forward(r.counterexample.x))


def test_portfolio_off_and_on_agree_and_off_is_reproducible():
    for seed in range(8):
        net, q = _wide(seed, [seed % 3])
        on = bab.decide(net, q, seed=seed)
        off = bab.decide(net, q, seed=seed, config={"portfolio": False})
        off2 = bab.decide(net, q, seed=seed, config={"portfolio": False})
        assert on.status is off.status is off2.status
        assert "winner" not in off.stats and off.stats["nodes"] == off2.stats["nodes"]


def test_bad_portfolio_config_is_refused():
    from fearl.errors import ConfigError

    net, q = _wide(0, [0])
    with pytest.raises(ConfigError):
        bab.decide(net, q, config={"portfolio_after": -1})


ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_new_user_playground_property_is_decided_fast(tmp_path):
    """Issue 12: `s_y <= 0.15`, `z_1 >= 0.9`, forbid Down on the playground model.

    Before the portfolio: exact timed out at 60 s after 127k nodes (milp alone: 4.1 s).
    """
    from fearl.api import verify

    spec = ("(sensor s_x 0 1)\n(sensor s_y 0 1)\n(context z 64)\n(actions (Right 0) (Left 1) (Up 2) (Down 3))\n"
            "(property user_down (when (<= s_y 0.15)) (for-context (>= z_1 0.9)) (forbid Down))\n")
    p = tmp_path / "user_down.spec"
    p.write_text(spec)
    t = time.perf_counter()
    rep = verify(str(ROOT / "models/playground/module_s.onnx"), str(p), "exact", timeout=20)
    assert rep.status is Status.VIOLATED
    assert time.perf_counter() - t < 10
