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
from fearl.solvers.portfolio import MilpRace, MilpThread
from fearl.solvers.query import Query
from fearl.solvers.replay import replay
from fearl.spec.property import UnsafeSet

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="the race needs os.fork")

# no falsifier anywhere: the search proves or splits only
QUIET = {"root_pgd_starts": 0, "pgd_steps": 0, "falsify_every": 0, "samples_per_node": 0, "face_pin": 0.0,
         "region_lps": 0}  # no falsifier: the search alone stalls, so the race must answer


def _wide(seed, forbid):
    net = Network.random([6, 16, 16, 3], seed)
    return net, Query(Box(-np.ones(6), np.ones(6)), UnsafeSet.from_forbidden_actions(forbid, 3))


@pytest.mark.parametrize("engine", [MilpRace, MilpThread], ids=["process", "thread"])
@pytest.mark.parametrize("seed", range(4))
def test_race_answers_what_the_milp_answers(seed, engine):
    net, q = _wide(seed, [seed % 3])
    race = engine(net, q, MilpConfig(), time.perf_counter() + 60)
    st, x, _, stats = race.poll(wait=60)
    assert st is milp.decide(net, q).status and st in (Status.HOLDS, Status.VIOLATED)
    if st is Status.VIOLATED:
        assert replay(net, q, x)[0] is not None
    assert not race.running and "milp_nodes" in stats
    race.cancel()
    if engine is MilpThread:
        assert race.join(1.0)


def test_cancel_kills_and_reaps_the_child():
    net = Network.random([27, 32, 32, 3], 0)
    q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
    race = MilpRace(net, q, MilpConfig(), None)
    pid = race.pid
    assert pid is not None and race.poll() is None
    t0 = time.perf_counter()
    race.cancel()
    assert time.perf_counter() - t0 < 0.5  # killed, not waited for (it is reaped in the background)
    assert race.pid is None and race.fd is None
    for _ in range(300):  # reaped (by the race, not by this test) within seconds: no zombie left behind
        try:
            os.kill(pid, 0)  # succeeds while the pid exists, a zombie's included
        except ProcessLookupError:
            break
        time.sleep(0.01)
    else:
        pytest.fail("the killed child was never reaped")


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


def _child_cpu(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux /proc)."""
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="reads /proc")
def test_sliced_child_runs_only_inside_give():
    """No free core: the raced MILP is held stopped while the search runs (issue 12).

    Before, it ran beside the search and also took the CPU after every level:
    on a loaded 2-core machine `exact` took 5x as long as without the race.
    """
    net = Network.random([27, 32, 32, 3], 0)  # a MILP that runs for far longer than this test
    q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
    race = MilpRace(net, q, MilpConfig(), None, sliced=True)
    try:
        time.sleep(0.05)
        c0 = _child_cpu(race.pid)
        time.sleep(0.4)  # the search's slice: the child must not run
        c1 = _child_cpu(race.pid)
        assert c1 - c0 <= 0.02
        assert race.give(0.4) is None and race.running
        c2 = _child_cpu(race.pid)
        assert c2 - c1 >= 0.03 and 0.35 <= race.given <= 1.0  # it ran in its slice
        time.sleep(0.3)
        assert _child_cpu(race.pid) - c2 <= 0.02  # and is held again after it
    finally:
        race.cancel()
    assert race.pid is None


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="Linux only (PR_SET_PDEATHSIG)")
def test_held_child_dies_with_its_parent():
    """A parent killed from outside must not leave its stopped MILP child behind."""
    import signal

    r, w = os.pipe()
    mid = os.fork()
    if mid == 0:  # the "search" process: start a sliced race, report the child's pid, wait to be killed
        try:
            os.close(r)
            net = Network.random([27, 32, 32, 3], 0)
            q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
            race = MilpRace(net, q, MilpConfig(), None, sliced=True)
            os.write(w, str(race.pid).encode())
            time.sleep(60)
        finally:
            os._exit(0)
    os.close(w)
    child = int(os.read(r, 64))
    os.close(r)
    time.sleep(0.2)
    os.kill(mid, signal.SIGKILL)
    os.waitpid(mid, 0)
    for _ in range(100):
        try:
            state = open(f"/proc/{child}/stat").read().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            break
        if state == "Z":  # killed, waiting for init to reap it
            break
        time.sleep(0.05)
    else:
        os.kill(child, signal.SIGKILL)
        pytest.fail(f"the raced MILP {child} outlived its parent (state {state})")


def test_child_has_a_session_of_its_own():
    """Under autogroup scheduling a child in the search's session halves the search's CPU share."""
    net = Network.random([27, 32, 32, 3], 0)
    q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
    race = MilpRace(net, q, MilpConfig(), None)
    try:
        for _ in range(200):  # the child calls setsid() right after the fork
            if os.getsid(race.pid) == race.pid:
                break
            time.sleep(0.01)
        assert os.getsid(race.pid) == race.pid != os.getsid(0)
    finally:
        race.cancel()


def test_unsliced_child_runs_beside_the_search():
    net = Network.random([27, 32, 32, 3], 0)
    q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
    race = MilpRace(net, q, MilpConfig(), None)
    try:
        time.sleep(0.05)
        c0 = _child_cpu(race.pid)
        time.sleep(0.5)
        assert _child_cpu(race.pid) - c0 >= 0.03 and race.given == 0.0
    finally:
        race.cancel()


@pytest.mark.parametrize("share", [0.25, None])
def test_sliced_or_side_by_side_race_still_wins(share, monkeypatch):
    net, q = _wide(0, [0])  # the search needs ~5000 nodes; the MILP ~0.6 s
    slow = bd._margins_chunk

    def slower(*a, **k):  # 10 ms more per level: the search alone takes >= 12 s, so even a MILP
        time.sleep(0.01)  # given a quarter of the time answers first (alone the search took 1.8 s,
        return slow(*a, **k)  # against 4 x 0.6 s for a quarter-share MILP: the race was a coin toss)

    monkeypatch.setattr(bd, "_margins_chunk", slower)
    r = bab.decide(net, q, config=dict(QUIET, batch=4, portfolio_share=share), deadline=time.perf_counter() + 30)
    want = milp.decide(net, q).status
    assert r.status is want and r.stats["winner"] == "milp" and r.stats["race_sliced"] is (share is not None)
    if share is not None:  # the MILP got at most its share of the time (plus one level's slice)
        searched = r.stats["seconds"] - r.stats["race_started"] - r.stats["race_given_s"]
        assert 0 < r.stats["race_given_s"] <= share / (1 - share) * searched + 0.5
    else:
        assert r.stats["race_given_s"] == 0.0


def test_side_by_side_search_never_waits_for_the_race(monkeypatch):
    """Issue 12: the search used to sleep for a level's time after every level while no core was idle.

    On a loaded 2-core machine that made `exact` 5x slower than without the race.  Now the
    search only polls the child (a non-blocking look) unless the race is time-sliced.
    """
    from fearl.solvers import portfolio

    waits = []
    poll = portfolio.MilpRace.poll

    def spy(self, wait=0.0):
        waits.append(wait)
        return poll(self, wait)

    monkeypatch.setattr(portfolio.MilpRace, "poll", spy)
    monkeypatch.setattr(os, "getloadavg", lambda: (8.0, 8.0, 8.0))  # what the old code read as "no idle core"
    net, q = _wide(0, [0])  # the MILP answers after some levels of the search
    r = bab.decide(net, q, config=dict(QUIET, batch=4, portfolio_engine="process"), deadline=time.perf_counter() + 30)
    assert r.status is milp.decide(net, q).status and r.stats["levels"] > 1
    assert waits and max(waits) == 0.0


def test_race_starts_after_portfolio_after_seconds(monkeypatch):
    """The race starts at the first level after ``portfolio_after`` (before: only at level 1, else never)."""
    net, q = _wide(0, [0])
    slow = bd._margins_chunk

    def sleepy(*a, **k):
        time.sleep(0.3)
        return slow(*a, **k)

    monkeypatch.setattr(bd, "_margins_chunk", sleepy)
    r = bab.decide(net, q, config=dict(QUIET, batch=1, portfolio_after=1.0), deadline=time.perf_counter() + 20)
    assert r.status is milp.decide(net, q).status
    assert r.stats["winner"] == "milp" and r.stats["race_started"] >= 1.0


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
    for bad in ({"portfolio_share": 0.0}, {"portfolio_share": 1.0}, {"portfolio_nice": -1}, {"portfolio_nice": 20},
                {"portfolio_engine": "fork"}, {"portfolio_wait_attack": -1.0}):
        with pytest.raises(ConfigError):
            bab.decide(net, q, config=bad)


def test_sharing_cores_puts_the_race_on_idle_cycles_only():
    from fearl.solvers.configs import BabConfig
    from fearl.solvers.registry import sharing_cores

    assert BabConfig().sharing_cores().portfolio_nice == 19
    for kept in (BabConfig(portfolio=False), BabConfig(portfolio_nice=5), BabConfig(portfolio_share=0.3)):
        assert kept.sharing_cores() == kept  # no race, or the user chose how it shares the CPU
    assert sharing_cores("exact", {"portfolio": True}).portfolio_nice == 19
    assert sharing_cores("milp", None) == MilpConfig()  # backends without helper processes: as resolved


@pytest.mark.skipif(not os.path.exists("/proc/self/autogroup"), reason="no scheduler autogroups")
def test_niced_child_yields_with_its_whole_session():
    """A nice-19 process alone in its own autogroup still takes a fair share; its group must be niced too."""
    net = Network.random([27, 32, 32, 3], 0)
    q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
    for nice, want in ((19, "nice 19"), (0, "nice 0")):
        race = MilpRace(net, q, MilpConfig(), None, sliced=True, nice=nice)  # held stopped once set up
        try:
            for _ in range(200):
                group = open(f"/proc/{race.pid}/autogroup").read()
                if os.getsid(race.pid) == race.pid and want in group:
                    break
                time.sleep(0.01)
            assert os.getsid(race.pid) == race.pid and want in group, group
        finally:
            race.cancel()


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
    # the Module S that models/playground/ shipped when the issue was filed (kept as test data)
    rep = verify(str(ROOT / "tests/data/playground_round2_module_s.onnx"), str(p), "exact", timeout=20)
    assert rep.status is Status.VIOLATED
    assert time.perf_counter() - t < 10


# --- the race in a thread (MilpThread) ------------------------------------------------------------
def _race_threads():
    import threading

    from fearl.solvers.portfolio import RACE_THREAD, join_races

    join_races(2.0)  # a cancelled race's thread ends at HiGHS's next check, not at cancel()
    return [t for t in threading.enumerate() if t.name == RACE_THREAD]


def test_thread_race_cancel_stops_highs_at_once():
    """Cancelling interrupts HiGHS mid-solve (its MIP callback): no solver is left running on a core."""
    net = Network.random([27, 32, 32, 3], 0)
    q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
    race = MilpThread(net, q, MilpConfig(), time.perf_counter() + 60)
    time.sleep(0.3)
    assert race.running and race.poll() is None  # this MILP takes far longer than 0.3 s
    t0 = time.perf_counter()
    race.cancel()
    assert race.join(0.5) and time.perf_counter() - t0 < 0.5  # HiGHS stopped mid-solve
    assert not race.running and race.poll() is None and not _race_threads()


def test_a_cancelled_decision_stops_before_any_milp():
    import threading

    net, q = _wide(0, [0])
    stop = threading.Event()
    stop.set()
    st, cex, why, stats = milp.decide_box(net, q, MilpConfig(), None, cancel=stop)
    assert st is Status.UNKNOWN and cex is None and why == "cancelled" and stats["milps"] == 0


def test_race_picks_a_thread_only_where_one_can_serve(monkeypatch):
    from fearl.solvers import portfolio

    net, q = _wide(0, [0])
    made = []
    monkeypatch.setattr(portfolio, "MilpThread", lambda *a, **k: made.append("thread"))
    monkeypatch.setattr(portfolio, "MilpRace", lambda *a, **k: made.append("process"))
    monkeypatch.setattr(portfolio, "_idle_core", lambda: True)
    portfolio.race(net, q, MilpConfig(), None)  # auto, idle core: a thread
    portfolio.race(net, q, MilpConfig(), None, sliced=True)  # a thread cannot be held stopped
    portfolio.race(net, q, MilpConfig(), None, nice=19)  # niceness is a process's session's
    portfolio.race(net, q, MilpConfig(), None, engine="process")
    monkeypatch.setattr(portfolio, "_idle_core", lambda: False)
    portfolio.race(net, q, MilpConfig(), None)  # auto, busy machine: a child in its own session
    portfolio.race(net, q, MilpConfig(), None, engine="thread")
    assert made == ["thread", "process", "process", "process", "process", "thread"]


@pytest.mark.skipif(not os.path.exists("/proc/loadavg"), reason="reads /proc/loadavg")
def test_no_idle_core_while_other_processes_fill_the_cores():
    import subprocess
    import sys

    from fearl.solvers.portfolio import _idle_core

    cores = len(os.sched_getaffinity(0))
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(max(cores - 1, 1))]
    try:
        time.sleep(0.3)
        assert _idle_core() is False
    finally:
        for p in busy:
            p.kill()
            p.wait()


@pytest.mark.parametrize("engine", ["thread", "process"])
def test_exact_agrees_whichever_engine_runs_the_race(engine):
    for seed in range(4):
        net, q = _wide(seed, [seed % 3])
        r = bab.decide(net, q, seed=seed, config=dict(QUIET, batch=4, portfolio_engine=engine),
                       deadline=time.perf_counter() + 60)
        assert r.status is milp.decide(net, q).status
        if r.status is Status.VIOLATED:
            assert replay(net, q, r.counterexample.x)[0] is not None
    assert not _race_threads()  # every race thread ended with its decision


def test_pools_still_fork_right_after_a_cancelled_race():
    """start_method() waits for FEARL's transient threads instead of falling back to spawn."""
    import multiprocessing
    import threading

    from fearl.parallel import TRANSIENT_THREAD, start_method

    net = Network.random([27, 32, 32, 3], 0)
    q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
    race = MilpThread(net, q, MilpConfig(), time.perf_counter() + 60)
    time.sleep(0.1)
    race.cancel()  # returns at once; the thread is typically still inside HiGHS here
    # threads that are not FEARL's (pytest-xdist's, say) rightly make it spawn
    others = [t for t in threading.enumerate()
              if t is not threading.main_thread() and not t.name.startswith(TRANSIENT_THREAD)]
    method = start_method()
    assert race.join(0.0)  # start_method() waited for it
    if not others and "fork" in multiprocessing.get_all_start_methods():
        assert method == "fork"


def _decide_with_attack(monkeypatch, attack, events, wait):
    """``exact`` on a wide query with ``attack`` as the falsifier and every race start logged to ``events``."""
    from fearl.solvers import falsify as fz
    from fearl.solvers import portfolio

    real_race = portfolio.race

    def race(*a, **k):
        events.append(("race",))
        return real_race(*a, **k)

    monkeypatch.setattr(fz, "falsify", attack)
    monkeypatch.setattr(portfolio, "race", race)
    net, q = _wide(0, [0])
    cfg = dict(QUIET, root_pgd_starts=256, root_pgd_steps=5, batch=4, portfolio_wait_attack=wait)
    r = bab.decide(net, q, config=cfg, deadline=time.perf_counter() + 30)
    assert r.status is milp.decide(net, q).status


@pytest.mark.parametrize("wait", [10.0, 0.0])
def test_race_waits_for_the_first_stage_of_the_root_attack(monkeypatch, wait):
    """The MILP starts once the cheap first stage (32 of 256 starts) has found nothing (or after ``wait`` s)."""
    events = []

    def falsify(*a, **k):  # an attack that finds nothing: the search and the race decide
        events.append(("attack", k.get("pgd_starts")))
        return None

    _decide_with_attack(monkeypatch, falsify, events, wait)
    assert ("race",) in events, events
    i = events.index(("race",))
    if wait > 0:
        assert events[i - 1] == ("attack", 32) and ("attack", 256) in events[i + 1:]
    else:
        assert ("attack", 32) in events[i + 1:] and ("attack", 256) in events[i + 1:]


def test_race_starts_inside_a_long_first_stage_after_the_wait(monkeypatch):
    """A slow first stage does not hold the MILP back longer than ``portfolio_wait_attack``."""
    events = []

    def slow_attack(*a, stop=None, **k):  # 20 "PGD steps" of 10 ms, checking stop() before each
        events.append(("attack", k.get("pgd_starts")))
        for _ in range(20):
            if stop is not None and stop():
                break
            events.append(("step",))
            time.sleep(0.01)
        return None

    _decide_with_attack(monkeypatch, slow_attack, events, 0.05)
    i = events.index(("race",))
    first = events.index(("attack", 32))
    steps_before = events[first + 1:i].count(("step",))
    assert ("attack", 256) not in events[:i]
    assert 1 <= steps_before < 20  # it waited, then started inside the first stage, not after it


def test_a_race_that_gives_up_does_not_cut_the_root_attack_short(monkeypatch):
    """Only a decision of the raced MILP ends the wide root attack; an UNKNOWN answer used to."""
    from fearl.solvers import falsify as fz
    from fearl.solvers import portfolio

    class GaveUp:  # a race whose MILP answered at once without deciding
        sliced, given, started = False, 0.0, time.perf_counter()
        answer = (Status.UNKNOWN, None, "highs status kUnknown", {})
        running = False

        def poll(self, wait=0.0):
            return self.answer

        def resume(self):
            pass

        def cancel(self):
            pass

    steps = {}

    def attack(*a, stop=None, **k):
        n = 0
        for _ in range(5):
            if stop is not None and stop():
                break
            n += 1
        steps[k.get("pgd_starts")] = n
        return None

    monkeypatch.setattr(fz, "falsify", attack)
    monkeypatch.setattr(portfolio, "race", lambda *a, **k: GaveUp())
    net, q = _wide(0, [0])
    cfg = dict(QUIET, root_pgd_starts=256, root_pgd_steps=5, batch=4, portfolio_wait_attack=0.0)
    bab.decide(net, q, config=cfg, deadline=time.perf_counter() + 30)
    assert steps[32] == 5 and steps[256] == 5


def test_a_new_race_does_not_wait_for_another_threads_live_race():
    """join_races() waits for cancelled races only, not for one another decision is still running."""
    from fearl.solvers.portfolio import join_races

    net = Network.random([27, 32, 32, 3], 0)
    q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
    live = MilpThread(net, q, MilpConfig(), time.perf_counter() + 60)  # takes far longer than 1 s
    try:
        t0 = time.perf_counter()
        join_races(1.0)
        assert time.perf_counter() - t0 < 0.5 and live.running
    finally:
        live.cancel()
        join_races(2.0)
    assert live.join(0.0)


@pytest.mark.parametrize("cancel", [True, False], ids=["cancelled", "running"])
def test_exit_while_a_race_thread_is_in_highs_does_not_abort(cancel):
    """A process that ends while its raced MILP thread is still inside HiGHS exits cleanly.

    Before, the daemon thread died in HiGHS's interrupt callback during interpreter shutdown and
    the C++ runtime aborted the process (exit status 134, "terminate called without an active
    exception") after its work was done: `fearl run-instances` on ACAS Xu with `exact`.
    """
    import subprocess
    import sys

    code = f"""
import time, numpy as np
from fearl.box import Box
from fearl.nn.network import Network
from fearl.solvers.configs import MilpConfig
from fearl.solvers.portfolio import MilpThread
from fearl.solvers.query import Query
from fearl.spec.property import UnsafeSet
net = Network.random([27, 64, 64, 3], 0)  # a MILP of ~128 binaries: seconds, so it is mid-solve at exit
q = Query(Box(-np.ones(27), np.ones(27)), UnsafeSet.from_forbidden_actions([0, 1], 3))
race = MilpThread(net, q, MilpConfig(lp_tighten_above=10**9), time.perf_counter() + 60)
time.sleep(0.5)
assert race.poll() is None, "the MILP must still be running for this test"
if {cancel}:
    race.cancel()
print("done")
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    assert p.stdout.strip() == "done" and "terminate called" not in p.stderr
