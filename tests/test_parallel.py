"""fearl.parallel: the one executor, and that N workers give the single-process answers (issue 12 item 5)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from result_docs import strip_timing

from fearl.errors import ConfigError
from fearl.parallel import Failed, LocalExecutor, Slot, check_workers, default_workers, executor
from fearl.pipeline import FairDeadline

DATA = Path(__file__).resolve().parent / "data"
VNN = DATA / "vnncomp" / "test"


# --- module-level work functions (they must pickle by reference) -----------------------------
def square(shared, item, seed, slot):
    return (shared or 0) + item * item + seed


def pid_of(shared, item, seed, slot):
    time.sleep(0.2)
    return os.getpid()


def sleepy(shared, item, seed, slot):
    t0 = time.perf_counter()
    deadline, overall = slot.deadlines()
    if deadline is not None:
        time.sleep(max(0.0, min(deadline - time.perf_counter(), 5.0)))
    return (slot.item_s, slot.total_s, time.perf_counter() - t0)


def stubborn(shared, item, seed, slot):
    if not slot.expired:
        time.sleep(1.5)  # ignores its deadline (the executor cannot stop it, but starts nothing late)
    return (slot.item_s, os.getpid())


def die_on_two(shared, item, seed, slot):
    if item == 2:
        os._exit(3)  # the worker process dies without answering
    return item


def boom(shared, item, seed, slot):
    raise ValueError(f"bad item {item}")


# --- the executor ------------------------------------------------------------------------------
def test_workers_must_be_positive_integers():
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ConfigError, match="workers"):
            check_workers(bad)
        with pytest.raises(ConfigError, match="workers"):
            executor(bad)
    assert check_workers(None) is None and check_workers(3) == 3
    assert LocalExecutor().workers == default_workers() >= 1


def test_one_worker_runs_in_order_in_this_process():
    seen = []
    out = executor(1).map(square, [3, 1, 2], shared=10, seed=5, on_done=lambda i, r: seen.append((i, r)))
    assert out == [24, 16, 19] and seen == [(0, 24), (1, 16), (2, 19)]


def test_one_worker_slots_are_the_fair_deadline_shares():
    # workers=1 is today's path: each item gets what FairDeadline.slot() would give it
    def fn(shared, item, seed, slot):
        got.append(slot)
        return item

    got: list[Slot] = []
    t0 = time.perf_counter()
    executor(1).map(fn, range(4), timeout=40.0, start=t0)
    clock = FairDeadline(40.0, 4, start=t0)
    for s in got:
        assert s.item_s == pytest.approx(clock.slot() - time.perf_counter(), abs=0.05)
        assert s.total_s == pytest.approx(40.0, abs=0.05)
        clock.done()
    assert got[0].item_s == pytest.approx(10.0, abs=0.05)
    # weights: an item of weight 3 among 4 units gets 3/4 of the time
    got.clear()
    executor(1).map(fn, [0, 1], timeout=40.0, weights=[3, 1])
    assert got[0].item_s == pytest.approx(30.0, abs=0.05)
    with pytest.raises(ValueError, match="weights"):
        executor(1).map(fn, [0, 1], weights=[1])


def test_processes_give_the_same_results_in_item_order():
    with executor(2) as ex:
        done = []
        out = ex.map(square, list(range(7)), shared=1, seed=2, on_done=lambda i, r: done.append(i))
        pids = ex.map(pid_of, range(4))
    assert out == executor(1).map(square, list(range(7)), shared=1, seed=2)
    assert sorted(done) == list(range(7))
    assert os.getpid() not in pids and len(set(pids)) == 2  # two worker processes, not this one


def test_global_deadline_is_kept_and_late_items_run_here_expired():
    t0 = time.perf_counter()
    out = executor(2).map(sleepy, range(5), timeout=2.0, start=t0)
    wall = time.perf_counter() - t0
    assert wall < 2.0 + 2.5  # the pool's start-up, then no item runs past the overall deadline
    for item_s, total_s, took in out:
        assert item_s <= total_s <= 2.0 and took <= item_s + 0.5
    assert out[0][0] == pytest.approx(2.0 * 2 / 5, abs=0.3)  # 2 workers x 2 s shared by 5 items
    # items dispatched after the deadline get an empty slot and only report their timeout, here
    with executor(2) as ex:
        ex.map(pid_of, range(2))  # the pool is up: its start-up on a loaded machine is not in the budget
        out = ex.map(stubborn, range(4), timeout=0.8)
    assert [item_s > 0 for item_s, _ in out] == [True, True, False, False]
    assert [pid == os.getpid() for _, pid in out] == [False, False, True, True]


def nap(shared, item, seed, slot):
    # sleeps its own length (shared[item]) or its slot, whichever ends first
    deadline, _ = slot.deadlines()
    time.sleep(max(0.0, min(shared[item], deadline - time.perf_counter())))
    return slot.item_s, slot.total_s


def test_an_item_in_flight_counts_for_its_remaining_time_only():
    # 4 items, 2 workers, 4 s: items 0 and 1 get 2 s each; item 1 returns after 0.5 s. Item 2 then gets
    # the workers' free time (what is left x 2, less item 0's remaining time) over the 2 items left:
    # about 2.75 s. Counting item 0 as a whole unit (left x 2 / 3 items) gave it about 2.3 s and left a
    # worker idle at the end. The expected values are computed from the slots' own clock readings, so
    # a loaded machine (item 1 returning late) does not change the verdict.
    with executor(2) as ex:
        ex.map(pid_of, range(2))  # the pool is up before the clock starts
        out = ex.map(nap, range(4), shared=[9.0, 0.5, 9.0, 9.0], timeout=4.0)
    (s0, left0), (s1, _), (s2, left2), (s3, left3) = out
    assert s0 == pytest.approx(2.0, abs=0.2) and s1 == pytest.approx(2.0, abs=0.2)
    assert left0 - left2 < s0  # item 1 came back while item 0 still ran
    remaining0 = s0 - (left0 - left2)  # item 0's promised time still to run when item 2 started
    assert s2 == pytest.approx(min(left2, (2 * left2 - remaining0) / 2), abs=0.05)
    assert s2 > 2 * left2 / 3 + 0.2  # the old share, item 0 counted whole
    assert s3 == pytest.approx(left3, abs=0.05)  # the last item: all that is left (item 2 ends later)


def test_a_dead_worker_fails_its_item_only():
    out = executor(2).map(die_on_two, range(6))
    assert isinstance(out[2], Failed) and "died" in out[2].reason
    # the one other item in flight with it (2 workers) may be lost too -- which one depends on
    # timing -- and the rest are answered, by a fresh pool after the break
    lost = [i for i, r in enumerate(out) if isinstance(r, Failed)]
    assert len(lost) <= 2 and all(out[i] == i for i in range(6) if i not in lost)


def test_an_exception_of_fn_is_raised_as_in_one_process():
    with pytest.raises(ValueError, match="bad item"):
        executor(2).map(boom, range(3))
    with pytest.raises(ValueError, match="bad item 0"):
        executor(1).map(boom, range(3))


def test_ray_is_optional(monkeypatch):
    # `import fearl` and every non-distributed path work without ray; --ray without it is a ConfigError
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # as if it were not installed
    assert executor(2).map(square, [1, 2]) == [1, 4]
    with pytest.raises(ConfigError, match="fearl\\[distributed\\]"):
        executor(2, ray="auto")


# --- N workers = one process: sweep, verify, certify ----------------------------------------


def test_sweep_on_two_workers_equals_one_process(tmp_path):
    from fearl.vnncomp import read_instances_csv, solve_instances

    todo = read_instances_csv(VNN / "instances.csv")
    seen = []
    one = solve_instances(todo, backend="milp", seed=4, workers=1)
    two = solve_instances(todo, backend="milp", seed=4, workers=2, results_dir=tmp_path,
                          on_result=lambda inst, res: seen.append(inst.line))
    assert [i.line for i, _ in two] == [i.line for i, _ in one] and sorted(seen) == [i.line for i, _ in one]
    assert [strip_timing(r.to_json()) for _, r in two] == [strip_timing(r.to_json()) for _, r in one]
    assert {r.word for _, r in one} >= {"sat", "unsat"}
    assert len(list(tmp_path.glob("*.txt"))) == len(todo)


def test_root_gap_is_zero_where_root_bounds_prove_and_positive_where_they_do_not():
    from fearl.vnncomp import Instance, read_instances_csv, root_gap

    todo = {i.onnx.stem: i for i in read_instances_csv(VNN / "instances.csv")}
    assert root_gap(todo["test_unsat"]) == 0.0 and root_gap(todo["test_nano"]) == 0.0
    assert root_gap(todo["test_sat"]) > 0.0  # a violated instance: no bound proves it
    missing = Instance(VNN / "onnx" / "missing.onnx", todo["test_sat"].vnnlib, 60.0, 1)
    assert root_gap(missing) == 0.0  # an ordering hint only: the error is the instance's own, when it runs


def test_dispatch_weights_rank_by_timeout_then_root_gap(tmp_path):
    from fearl.vnncomp import dispatch_weights, read_instances_csv

    lines = ["onnx/test_sat.onnx,vnnlib/test_prop.vnnlib,60", "onnx/test_unsat.onnx,vnnlib/test_prop.vnnlib,60",
             "onnx/test_nano.onnx,vnnlib/test_nano.vnnlib,300", "onnx/test_tiny.onnx,vnnlib/test_tiny.vnnlib,60"]
    csv = tmp_path / "instances.csv"
    csv.write_text("".join(f"{VNN}/{ln.split(',')[0]},{VNN}/{ln.split(',')[1]},{ln.split(',')[2]}\n" for ln in lines))
    todo = read_instances_csv(csv)
    assert dispatch_weights(todo) == [2.0, 1.0, 3.0, 1.0]  # longest timeout first, then the open root gap
    assert dispatch_weights(todo, budget_s=0.0) == [1.0, 1.0, 2.0, 1.0]  # no time to estimate: timeout alone


def test_a_sweep_on_several_workers_hands_out_the_biggest_first(monkeypatch):
    import fearl.parallel as parallel
    import fearl.vnncomp as vnncomp

    seen = []
    real = parallel.Executor.map
    monkeypatch.setattr(parallel.Executor, "map", lambda self, *a, **k: seen.append(k.get("weights")) or real(self, *a, **k))
    todo = vnncomp.read_instances_csv(VNN / "instances.csv")
    est = vnncomp.solve_instances(todo, backend="milp", workers=2)
    kept = vnncomp.solve_instances(todo, backend="milp", workers=2, order="file")
    one = vnncomp.solve_instances(todo, backend="milp", workers=1)
    assert seen[0] == vnncomp.dispatch_weights(todo) and seen[1] is None and seen[2] is None
    assert [r.word for _, r in est] == [r.word for _, r in kept] == [r.word for _, r in one]
    with pytest.raises(ValueError, match="order"):
        vnncomp.solve_instances(todo, workers=2, order="size")


def test_workers_that_fill_the_cores_run_the_raced_milp_on_idle_cycles(monkeypatch):
    # 45 ACAS Xu instances, 2 cores: 2 workers each racing a full-priority MILP took 317 s against 224 s
    # for one worker, and 2 instances timed out; with the race at nice 19, 140 s (docs/performance.md)
    import fearl.vnncomp as vnncomp
    from fearl.api import verify

    one = verify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "exact", seed=1, workers=1)
    two = verify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "exact", seed=1, workers=2)
    assert one.config["exact"]["portfolio_nice"] == 0 and two.config["exact"]["portfolio_nice"] == 19
    assert [p.status for p in two.properties] == [p.status for p in one.properties]
    calls = []
    real = vnncomp.registry.sharing_cores
    monkeypatch.setattr(vnncomp.registry, "sharing_cores", lambda b, c: calls.append(b) or real(b, c))
    todo = vnncomp.read_instances_csv(VNN / "instances.csv")[:2]
    words = [[r.word for _, r in vnncomp.solve_instances(todo, backend="exact", workers=w)] for w in (1, 2)]
    assert calls == ["exact"] and words[0] == words[1]  # only the pool's instances yield their race


@pytest.mark.parametrize("backend, config", [("milp", None), ("exact", {"portfolio": False})])
def test_verify_on_two_workers_equals_one_process(backend, config):
    from fearl.api import verify

    for model in ("tiny_unsafe.onnx", "tiny_safe.onnx"):
        one = verify(DATA / model, DATA / "tiny.spec", backend, config=config, seed=1, workers=1)
        two = verify(DATA / model, DATA / "tiny.spec", backend, config=config, seed=1, workers=2)
        assert len(one.properties) == 2
        assert strip_timing(two.to_json()) == strip_timing(one.to_json())
        seeds = [[b.result.seed for p in rep.properties for b in p.boxes] for rep in (one, two)]
        assert seeds[0] == seeds[1] == [1] * len(seeds[0])  # every box decided with the run's seed
    assert one.status.value == "holds"


def test_verify_on_two_workers_keeps_the_global_timeout():
    from fearl.api import verify

    t0 = time.perf_counter()
    rep = verify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "exact", timeout=1e-3, workers=2)
    assert time.perf_counter() - t0 < 5.0
    assert {b.result.status.value for p in rep.properties for b in p.boxes} <= {"timeout", "violated", "holds"}
    assert rep.status.value in ("timeout", "violated")


SMALL_EPROVE = {"n_points": 300, "rho": 0.02, "delta": 0.99, "max_depth": 8, "sample_from_depth": 3}


@pytest.mark.parametrize("backend, config", [("enumerate", None), ("eprove", SMALL_EPROVE)])
def test_certify_on_two_workers_equals_one_process(backend, config):
    from fearl.certify import certify

    one = certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", backend, config=config, seed=7, workers=1)
    two = certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", backend, config=config, seed=7, workers=2)
    assert len(one.properties) == 2 and one.status.value == "violated"
    assert two.content_digest() == one.content_digest()
    assert two.content_json() == one.content_json()
    assert set(two.timings) == set(one.timings)  # per-stage timings summed over the workers


def test_progress_bars_start_after_the_workers():
    # the bar's refresh thread starts in on_start, so the workers are still forked (or spawned) cleanly
    import multiprocessing

    from fearl.api import verify
    from fearl.certify import certify
    from fearl.parallel import start_method

    started = []
    executor(2).map(square, [1, 2], on_start=lambda: started.append(len(multiprocessing.active_children())))
    assert len(started) == 1 and started[0] >= 1  # called once, with the workers already running
    rep = verify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "milp", workers=2, progress=True)
    assert rep.status.value == "violated" and len(rep.properties) == 2
    cert = certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "enumerate", workers=2, progress=True)
    assert cert.content_digest() == certify(DATA / "tiny_unsafe.onnx", DATA / "tiny.spec", "enumerate").content_digest()
    assert start_method() in ("fork", "spawn")


def test_a_dead_worker_is_an_error_row_or_error_boxes_not_a_lost_run(monkeypatch):
    # forked workers inherit the patched functions below (spawned ones would re-import the real ones)
    import fearl.api
    import fearl.parallel
    import fearl.vnncomp
    from fearl.vnncomp import read_instances_csv, solve_instances

    monkeypatch.setattr(fearl.parallel, "start_method", lambda: "fork")
    real_solve = fearl.vnncomp.solve_instance

    def dies_on_small(onnx, vnnlib, **kw):
        if "small" in str(onnx):
            os._exit(9)
        return real_solve(onnx, vnnlib, **kw)

    monkeypatch.setattr(fearl.vnncomp, "solve_instance", dies_on_small)
    rows = solve_instances(read_instances_csv(VNN / "instances.csv"), backend="milp", workers=2)
    words = {i.onnx.name: r.word for i, r in rows}
    assert words["test_small.onnx"] == "error" and "died" in dict((i.onnx.name, r.reason) for i, r in rows)[
        "test_small.onnx"]
    assert len(rows) == 5 and sum(w != "error" for w in words.values()) >= 2  # the others still ran

    real_decide = fearl.api._decide_property

    def dies_on_edges(job, index, *a, **kw):
        if job.spec.properties[index].name == "p_edges":
            os._exit(9)
        return real_decide(job, index, *a, **kw)

    monkeypatch.setattr(fearl.api, "_decide_property", dies_on_edges)
    rep = fearl.api.verify(DATA / "tiny_safe.onnx", DATA / "tiny.spec", "milp", workers=2)
    edges = rep.property("p_edges")
    assert edges.status.value == "error" and all("died" in b.result.reason for b in edges.boxes)
    assert rep.status.value == "error"  # never "holds" with a property not decided
