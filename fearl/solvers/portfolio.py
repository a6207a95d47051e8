"""A second engine raced beside the branch and bound: the MILP on the whole box.

The input-splitting search (:mod:`fearl.solvers.bab`) and the big-M MILP
(:mod:`fearl.solvers.milp`) are each fast where the other is slow: the search
proves wide, nearly linear boxes with a few bound calls; the MILP finds deep,
corner-located violations in 2x32 heads over wide context boxes that the
search needs 10^5 nodes for (the "new user" playground property: 60 s timeout
vs 4 s).  :func:`race` runs :func:`fearl.solvers.milp.decide_box` on the
root box beside the search, in a thread of this process (:class:`MilpThread`:
HiGHS releases the GIL; the default while a core is idle) or in a forked child
process (:class:`MilpRace`); the search polls it between levels, takes its
answer if it is a decision, and stops it (HiGHS's interrupt callback for the
thread, ``SIGKILL`` for the child) as soon as either side decides.

Soundness is unchanged: the child's ``HOLDS`` is the MILP's own (margin-
enlarged unsafe set, trust range, exact z3 re-check; docs/soundness.md), and
its witness is replayed again in the parent (canonical float64 forward) before
it is reported.  An ``UNKNOWN``/``TIMEOUT``/``ERROR`` from the child is
ignored: the search goes on alone.

Determinism: both engines are deterministic and complete, so the *status* does
not depend on which finishes first (except answers inside the MILP's margin,
which are ``UNKNOWN`` either way or re-decided exactly); the witness and the
statistics may (``stats["winner"]`` says which engine answered).  Set
``BabConfig.portfolio = False`` for bit-reproducible runs.

Sharing the CPU.  By default the child runs beside the search, in a session
(scheduler autogroup) of its own, and the search never waits for it: it only
looks at the pipe between levels.  With ``sliced=True``
(``BabConfig.portfolio_share``) the two engines time-slice instead: the child
is held stopped (``SIGSTOP``) while the search runs and resumed (``SIGCONT``)
only for the slices the search gives it (:meth:`MilpRace.give`).  Before, the
search slept after every level while the load average said no core was idle,
and on a loaded 2-core machine an ACAS Xu sweep took 5x as long as without the
race (docs/perf-solvers.md has the before/after figures).  The child dies with
its parent (Linux ``PR_SET_PDEATHSIG``).  With ``BabConfig.portfolio_nice``
the child and its session yield to everything else (it runs on idle cycles):
what a pool of workers that already fills the cores uses
(:meth:`fearl.solvers.configs.BabConfig.sharing_cores`).

The forked child only on POSIX (``os.fork``); elsewhere, or if the fork fails,
there is no race in a process (a thread race needs no fork).
"""

from __future__ import annotations

import atexit
import os
import pickle
import select
import signal
import threading
import time

from fearl.parallel import TRANSIENT_THREAD
from fearl.result import Status

#: The raced MILP's thread name (:class:`MilpThread`).
RACE_THREAD = TRANSIENT_THREAD + "milp-race"


def _die_with(parent: int) -> None:
    """In the child: be killed when the parent dies (Linux ``PR_SET_PDEATHSIG``).

    A sliced child is held stopped most of the time; without this, a parent
    killed from outside would leave it stopped forever.  Elsewhere a no-op.
    """
    if not os.uname().sysname == "Linux":
        return
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except Exception:
        return
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _own_session() -> None:
    """In the child: a session (hence, on Linux, a scheduler autogroup) of its own.

    With autogroups (the default on most Linux desktops and servers) the CPU is
    shared fairly between sessions, not processes: a child in the search's
    session splits the search's share with it, so on a loaded machine each
    engine runs at half speed.  In its own session it gets its own share
    (``BabConfig.portfolio_nice`` makes it yield to everything else instead).
    Measured on the loaded 2-core machine (5 ACAS Xu instances, same run):
    the search alone 13.2 s, the race in the search's session 23.8 s, in its
    own 16.8 s.
    """
    try:
        os.setsid()
    except OSError:
        pass


def _nice_group(nice: int) -> None:
    """In the child, after :func:`_own_session`: give its scheduler autogroup the same niceness.

    Linux shares the CPU between autogroups by the group's niceness, not its
    processes': a process at nice 19 alone in its own group still takes a
    fair share from every other session.  Setting the group's niceness
    (``/proc/self/autogroup``; raising it needs no privilege) makes the child
    yield to everything else -- it then runs on idle cycles only.  Best effort:
    without autogroups there is nothing to set, and the process's own
    niceness already applies.
    """
    try:
        with open("/proc/self/autogroup", "w") as f:
            f.write(str(int(nice)))
    except OSError:
        pass


def _reap_soon(pid: int) -> None:
    """Reap a child that was just killed, or has sent its answer, without waiting for it to end.

    A child takes 5-15 ms to release its memory once killed or done (10-30 %
    of a fast decision); waiting for it would put that on every decision,
    whichever engine won.  Reaped at once if it is already gone,
    else by a daemon thread blocked in ``waitpid`` (no zombie stays behind).
    """
    try:
        done, _ = os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        return
    if done:
        return
    import threading

    def wait() -> None:
        try:
            os.waitpid(pid, 0)
        except ChildProcessError:
            pass

    threading.Thread(target=wait, name=f"{TRANSIENT_THREAD}reap-{pid}", daemon=True).start()


class MilpRace:
    """The root-box MILP in a child process.

    Args:
        net: the network.
        query: the whole query (box + unsafe set).
        cfg: :class:`fearl.solvers.configs.MilpConfig` of the MILP.
        deadline: absolute ``time.perf_counter()`` limit (the clock is
            system-wide, so the child honours the same deadline).
        layer_bounds: optional neuron bounds of the root box (big-M constants).
        sliced: hold the child stopped except inside :meth:`give` (the
            engines time-slice instead of running side by side).
        nice: niceness added to the child (0: the search's priority).

    Attributes:
        given: seconds of wall-clock time the child was let run in
            :meth:`give` (sliced races only).
    """

    def __init__(self, net, query, cfg, deadline: float | None, layer_bounds=None, sliced: bool = False,
                 nice: int = 0) -> None:
        self.pid: int | None = None
        self.fd: int | None = None
        self.started = time.perf_counter()
        self.answer: tuple | None = None
        self.sliced = sliced
        self.given = 0.0
        self._stopped = False
        if not hasattr(os, "fork"):
            return
        join_races()  # never fork while a cancelled MILP thread is still inside HiGHS
        r, w = os.pipe()
        parent = os.getpid()
        try:
            pid = os.fork()
        except OSError:
            os.close(r)
            os.close(w)
            return
        if pid == 0:  # child: decide, send, exit without running any of the parent's cleanup
            code = 0
            try:
                os.close(r)
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                _die_with(parent)
                _own_session()
                if nice:
                    os.nice(nice)
                    _nice_group(nice)
                if sliced:  # held until the parent gives it a slice (only now: it must die with the parent)
                    os.kill(os.getpid(), signal.SIGSTOP)
                from fearl.solvers import milp
                from fearl.solvers.bounds import single_blas

                try:
                    with single_blas():
                        st, cex, why, stats = milp.decide_box(net, query, cfg, deadline, layer_bounds=layer_bounds)
                    payload = (st.value, None if cex is None else cex.x, why, stats)
                except Exception as exc:  # reported as an error answer, which the parent ignores
                    payload = (Status.ERROR.value, None, f"{type(exc).__name__}: {exc}", {})
                data = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
                with os.fdopen(w, "wb") as f:
                    f.write(data)
            except BaseException:
                code = 1
            finally:
                os._exit(code)
        os.close(w)
        self.pid, self.fd = pid, r
        if sliced:  # wait until the child has stopped itself
            try:
                _, status = os.waitpid(pid, os.WUNTRACED)
            except ChildProcessError:
                status = 0
            if os.WIFSTOPPED(status):
                self._stopped = True
            else:  # it ended at once: its answer (or EOF) is in the pipe, already reaped
                self.pid = None

    def _signal(self, sig) -> None:
        if self.pid is None:
            return
        try:
            os.kill(self.pid, sig)
        except ProcessLookupError:  # already exited: its answer (or EOF) is in the pipe
            pass
        self._stopped = sig == signal.SIGSTOP

    def resume(self) -> None:
        """Let a held child run (no-op if it is not held)."""
        if self._stopped:
            self._signal(signal.SIGCONT)

    def give(self, seconds: float):
        """Let a sliced child run for up to ``seconds`` (its answer ends the slice early).

        Returns:
            the child's answer, as :meth:`poll`, or ``None``.
        """
        if not self.running or seconds <= 0:
            return self.answer
        t = time.perf_counter()
        self.resume()
        try:
            return self.poll(seconds)
        finally:
            self.given += time.perf_counter() - t
            if self.sliced and self.running:
                self._signal(signal.SIGSTOP)

    @property
    def running(self) -> bool:
        return self.pid is not None and self.answer is None

    def poll(self, wait: float = 0.0):
        """The child's answer ``(status, x or None, reason, stats)`` once it has one, else ``None``.

        Args:
            wait: seconds to block waiting for it (0: just look).
        """
        if self.answer is not None or self.fd is None:
            return self.answer
        ready, _, _ = select.select([self.fd], [], [], max(0.0, wait))
        if not ready:
            return None
        self.resume()  # a child stopped between its write and its exit would never send EOF
        chunks = []
        while True:
            b = os.read(self.fd, 1 << 16)
            if not b:
                break
            chunks.append(b)
        self._reap(kill=False)
        try:
            st, x, why, stats = pickle.loads(b"".join(chunks))
            self.answer = (Status(st), x, why, stats)
        except Exception:  # the child died without an answer (killed, out of memory)
            self.answer = (Status.ERROR, None, "portfolio MILP process ended without an answer", {})
        return self.answer

    def cancel(self) -> None:
        """Kill the child (if still running) and release its resources."""
        self._reap(kill=True)

    def _reap(self, kill: bool) -> None:
        if self.pid is not None:
            if kill:
                try:
                    os.kill(self.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            _reap_soon(self.pid)  # killed, or exiting after its answer: either way, do not wait for it
            self.pid = None
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def __del__(self) -> None:  # never leave a child behind
        try:
            self.cancel()
        except Exception:
            pass


class MilpThread:
    """The root-box MILP in a thread of this process: :class:`MilpRace`'s interface, no fork.

    HiGHS releases the GIL while it solves, so the MILP runs on a second core
    beside the search.  Against a forked child this saves the fork, the
    copy-on-write faults of both processes and the child's exit: measured on
    the trained heads of ``bench_fearl_hard.py`` (one warm process, quiet
    2-core machine), the raced MILP answered in 47 ms against 62 ms (Outdoor,
    a 43 ms MILP) and 22 ms against 37 ms (Playground, a 20 ms MILP).
    Cancelling sets an event that HiGHS's MIP-interrupt callback reads
    (:func:`fearl.solvers.milp.decide_box`'s ``cancel``); the thread then ends
    at HiGHS's next node or limit check.  :meth:`cancel` does not wait for
    that (waiting took 1-7 ms of a 15 ms decision: HiGHS checks only after
    its root node); whatever forks next waits instead (:func:`join_races`,
    :func:`fearl.parallel.start_method`), so no fork copies a running solver.
    An exact z3 re-check already under way (answers inside the MILP's margin)
    runs to its own limit (``MilpConfig.recheck_timeout``).

    Not for sliced races (a thread cannot be held stopped) nor niced ones (the
    niceness of a process's session is what shares cores with other
    workers): :func:`race` picks :class:`MilpRace` for those.

    Soundness is :class:`MilpRace`'s: the same ``decide_box``, and the caller
    replays any witness again.
    """

    sliced = False
    given = 0.0

    def __init__(self, net, query, cfg, deadline: float | None, layer_bounds=None) -> None:
        from fearl.solvers import milp
        from fearl.solvers.encoding import new_highs

        self.started = time.perf_counter()
        self.answer: tuple | None = None
        self._stop = threading.Event()
        self._done = threading.Event()
        self._out: list = []
        join_races()  # one raced MILP at a time: an earlier cancelled one may still be in its root node
        new_highs()  # HiGHS's one-time banner redirect touches fd 1: never from the thread

        def run() -> None:
            try:
                st, cex, why, stats = milp.decide_box(net, query, cfg, deadline, layer_bounds=layer_bounds,
                                                      cancel=self._stop)
                self._out.append((st, None if cex is None else cex.x, why, stats))
            except Exception as exc:  # reported as an error answer, which the caller ignores
                self._out.append((Status.ERROR, None, f"{type(exc).__name__}: {exc}", {}))
            finally:
                self._done.set()

        self._thread = threading.Thread(target=run, name=RACE_THREAD, daemon=True)
        self._thread.start()
        with _CANCELLED_LOCK:
            _LIVE[:] = [(t, e) for t, e in _LIVE if t.is_alive()] + [(self._thread, self._stop)]

    @property
    def running(self) -> bool:
        return self.answer is None and not self._stop.is_set()

    def resume(self) -> None:
        """No-op (a thread race is never held)."""

    def give(self, seconds: float):
        """As :meth:`MilpRace.give`; the thread always runs, so this only waits."""
        return self.poll(seconds)

    def poll(self, wait: float = 0.0):
        """The MILP's answer ``(status, x or None, reason, stats)`` once it has one, else ``None``."""
        if self.answer is not None or self._stop.is_set():
            return self.answer
        if not self._done.wait(max(0.0, wait)):
            return None
        self.answer = self._out[0]
        return self.answer

    def cancel(self) -> None:
        """Tell the MILP to stop (if still running); its thread ends on its own, at HiGHS's next check."""
        if self.answer is None and not self._stop.is_set():
            self._stop.set()
            with _CANCELLED_LOCK:
                _CANCELLED.append(self._thread)

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the thread to end; ``True`` if it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()


_CANCELLED: list = []  # threads of cancelled races that may still be inside HiGHS
_CANCELLED_LOCK = threading.Lock()
_LIVE: list = []  # (thread, stop event) of every race thread started and maybe still running


def _stop_races_at_exit(timeout: float = 30.0) -> None:
    """At interpreter exit: stop every race thread still in HiGHS and wait for it (atexit).

    A daemon thread still inside HiGHS when Python finalises dies in the
    MIP-interrupt callback, which then cannot take the GIL: the C++ runtime
    aborts the process ("terminate called without an active exception",
    exit status 134) after its work was done -- measured on VNN-COMP ACAS Xu
    with ``exact``, whose last decision's cancelled race was still in its
    root node.  atexit handlers run while daemon threads still can, and
    HiGHS stops at its next check once the event is set.
    """
    end = time.perf_counter() + timeout
    with _CANCELLED_LOCK:
        live = list(_LIVE)
    for _, stop in live:
        stop.set()
    for t, _ in live:
        if t is not threading.current_thread():
            t.join(max(0.0, end - time.perf_counter()))


atexit.register(_stop_races_at_exit)


def join_races(timeout: float = 1.0) -> None:
    """Wait (up to ``timeout`` s in all) for cancelled raced MILP threads to end: call before forking.

    Only cancelled races are waited for: another thread's decision racing its
    own MILP right now is left alone.
    """
    end = time.perf_counter() + timeout
    with _CANCELLED_LOCK:
        threads = list(_CANCELLED)
    for t in threads:
        if t is not threading.current_thread():
            t.join(max(0.0, end - time.perf_counter()))
    with _CANCELLED_LOCK:
        _CANCELLED[:] = [t for t in _CANCELLED if t.is_alive()]


def race(net, query, cfg, deadline: float | None, layer_bounds=None, sliced: bool = False, nice: int = 0,
         engine: str = "auto"):
    """The raced root MILP: a :class:`MilpThread` or a :class:`MilpRace` (a forked child).

    Args:
        engine: ``"thread"``, ``"process"``, or ``"auto"``: a thread unless
            the race is sliced or niced (those need a process), or no core
            is idle beside this process (:func:`_idle_core`), where a child
            in its own session gets a fair share of a busy machine and a
            thread would split this process's (see :func:`_own_session`).
    """
    if sliced or nice:
        engine = "process"
    elif engine == "auto":
        engine = "thread" if _idle_core() else "process"
    if engine == "thread":
        return MilpThread(net, query, cfg, deadline, layer_bounds=layer_bounds)
    return MilpRace(net, query, cfg, deadline, layer_bounds=layer_bounds, sliced=sliced, nice=nice)


def _idle_core() -> bool:
    """Whether a core is idle beside this process's search right now (Linux; elsewhere ``False``).

    Counts the runnable tasks of other processes: ``/proc/loadavg``'s
    instantaneous count less this process's own running threads (BLAS
    workers spin for a while after each call).  Not the load average: it
    counts this process's own earlier races, which would turn the thread off
    after a minute of exact decisions on an otherwise idle machine.
    """
    try:
        with open("/proc/loadavg") as f:
            runnable = int(f.read().split()[3].split("/")[0])
        ours = 0
        for tid in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{tid}/stat") as f:
                    ours += f.read().rsplit(")", 1)[1].split()[0] == "R"
            except OSError:  # the thread ended meanwhile
                pass
        cores = len(os.sched_getaffinity(0))
    except (OSError, ValueError, IndexError, AttributeError):
        return False
    return cores >= 2 and runnable - ours <= cores - 2
