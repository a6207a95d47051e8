"""fearl.pipeline: the one orchestration loop (deadlines, dimension checks, loading, progress)."""

from __future__ import annotations

import io
import time
from pathlib import Path

import pytest
from rich.console import Console

from fearl.errors import VerificationError, VerificationErrorList
from fearl.nn.network import Network
from fearl.pipeline import FairDeadline, ProgressBar, check_dims, check_io, load_model, load_spec

DATA = Path(__file__).parent / "data"


def test_fair_deadline_shares_what_is_left():
    clock = FairDeadline(10.0, 4, start=time.perf_counter())
    first = clock.slot() - time.perf_counter()
    assert 2.4 < first <= 2.5  # 10 s over 4 units
    clock.done(3)
    last = clock.slot() - time.perf_counter()
    assert 9.0 < last <= 10.0  # the one unit left gets all the time left (never past the deadline)
    assert clock.slot() <= clock.deadline and not clock.expired()
    assert FairDeadline(None, 3).slot() is None
    gone = FairDeadline(1.0, 2, start=time.perf_counter() - 5)
    assert gone.expired() and gone.slot() == gone.deadline


def test_loaders_and_dimension_checks():
    net, path = load_model(DATA / "tiny_safe.onnx")
    spec, spath = load_spec(DATA / "tiny.spec")
    assert path.endswith("tiny_safe.onnx") and spath.endswith("tiny.spec")
    check_dims(net, spec)
    with pytest.raises(VerificationErrorList) as ei:  # every mismatch at once, and still a VerificationError
        check_dims(Network.random([net.input_dim + 1, 4, net.output_dim + 1]), spec)
    assert isinstance(ei.value, VerificationError) and len(ei.value.errors) == 2
    check_io(net, net.input_dim, net.output_dim, "here")
    with pytest.raises(VerificationError, match="here: property has 9 inputs"):
        check_io(net, 9, net.output_dim, "here")


def _frames(on_finish: bool):
    con = Console(file=io.StringIO(), force_terminal=True, width=160)
    bar = ProgressBar(True, deadline=time.perf_counter() + 30, console=con)
    advance = bar.task("p1", 2)
    advance(name="p1")
    bar.p.refresh()
    running = con.file.getvalue().rsplit("\r", 1)[-1]
    if on_finish:
        advance(name="p2")
        bar.p.refresh()
    done = con.file.getvalue().rsplit("\r", 1)[-1]
    bar.close()
    return running, done


def test_progress_shows_boxes_elapsed_and_deadline_and_stops_when_finished():
    running, done = _frames(True)
    assert "1/2" in running and "deadline in" in running
    assert "2/2" in done and "done" in done and "deadline in" not in done


def test_progress_off_is_silent():
    bar = ProgressBar(False)
    assert bar.task("x", 1) is None
    bar.close()


def test_fair_deadline_shares_by_weight():
    clock = FairDeadline(10.0, 1.0, start=time.perf_counter())
    assert 2.4 < clock.slot(0.25) - time.perf_counter() <= 2.5  # a quarter of the weight, a quarter of the time
    clock.done(0.25)
    assert 9.0 < clock.slot(0.75) - time.perf_counter() <= 10.0  # the last weight: all that is left
