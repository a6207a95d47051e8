"""Scale-out: the one executor that spreads independent items over processes or a Ray cluster.

Every parallel entry point of FEARL (instances of a sweep,
:func:`fearl.vnncomp.solve_instances`; properties of a spec,
:func:`fearl.api.verify`; properties of a certification,
:func:`fearl.certify.api.certify`) hands its work to :meth:`Executor.map`::

    with executor(workers=2) as ex:             # or executor(ray="auto")
        results = ex.map(solve_one, items, shared=ctx, seed=0, timeout=60.0)

``fn(shared, item, seed, slot)`` is a module-level (picklable) function; it
must depend on nothing but its arguments, so the results are the same
whichever worker ran an item and in whichever order: a run with ``N`` workers
gives the single-process run's answers (timing fields aside; backends that race
engines against each other may differ in *which* witness they report, never
in the verdict).  ``shared`` is sent once per worker (a process pool's
initializer, one Ray object), the items one by one.

Time: ``timeout`` is one wall-clock limit for the whole map.  Each item gets a
:class:`Slot` when it is dispatched: its share of the workers' free time,
``(left * workers - what the items in flight still have) * weight / weight of
the items not yet dispatched`` (never more than what is left), and the time
left overall.  An item in flight counts for its remaining time only, so the
time an item leaves unused (it finished early) goes to the items after it, and
no worker idles at the end while another still runs a short last item.
Several workers take the items heaviest first (ties in item order); one worker
takes them in item order.  With one worker this is exactly
:class:`fearl.pipeline.FairDeadline`'s share.  The worker turns the slot into
its own deadlines (:meth:`Slot.deadlines`) when it starts, so no clock is
compared across machines.  An item dispatched after the deadline gets an
empty slot and runs in the calling process (it only reports its timeout).

Executors:

* ``workers=1`` (the default of the library entry points): every item runs in
  the calling process, in order -- today's single-process path;
* ``workers=N > 1``: a pool of ``N`` local processes (forked from a
  single-threaded caller, else spawned: :func:`start_method`; each with BLAS
  limited to one thread), at most ``N`` items in flight;
* ``ray=ADDRESS`` (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``, or
  ``"local"`` for a private local cluster): Ray tasks of one CPU each, at most
  ``workers`` (default: the cluster's CPUs) in flight.  Needs the optional
  extra ``fearl[distributed]``; nothing else imports ``ray``.

A worker that dies (killed, out of memory, a lost Ray node) makes its items
:class:`Failed` (the caller reports them as errors); an exception raised by
``fn`` itself is re-raised in the caller, as in the single-process run.

Layer 0 (foundations): it imports only :mod:`fearl.errors`.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from fearl.errors import ConfigError

__all__ = ["Slot", "Failed", "Executor", "LocalExecutor", "RayExecutor", "executor", "default_workers",
           "check_workers", "start_method", "RAY_VERSION", "TRANSIENT_THREAD"]

#: Name prefix of FEARL's short-lived helper threads (a cancelled raced MILP, a killed child's
#: reaper): they end within milliseconds, so :func:`start_method` waits for them rather than
#: give up forking.
TRANSIENT_THREAD = "fearl-transient-"

#: The Ray release the ``[distributed]`` extra pins (pyproject.toml).
RAY_VERSION = "2.60.0"


@dataclass(frozen=True)
class Slot:
    """The time one item is given when it is dispatched (seconds, ``None``: no limit).

    Attributes:
        item_s: this item's share.
        total_s: what is left of the whole run's limit.
    """

    item_s: float | None = None
    total_s: float | None = None

    def deadlines(self, now: float | None = None) -> tuple[float | None, float | None]:
        """``(item deadline, overall deadline)`` as local ``time.perf_counter()`` values."""
        now = time.perf_counter() if now is None else now
        return (None if self.item_s is None else now + self.item_s,
                None if self.total_s is None else now + self.total_s)

    @property
    def expired(self) -> bool:
        """No time is left for the item."""
        return self.item_s is not None and self.item_s <= 0.0


@dataclass(frozen=True)
class Failed:
    """The result of an item whose worker died before it answered.

    Attributes:
        reason: what happened (the worker's exit, a lost node...).
    """

    reason: str


def default_workers() -> int:
    """The number of cores this process may use (``sched_getaffinity``, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def check_workers(workers, option: str = "workers") -> int | None:
    """``workers`` as an int >= 1 (``None`` stays ``None``: the default).

    Raises:
        ConfigError: not an integer, or < 1.
    """
    if workers is None:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"{option} must be an integer >= 1, got {workers!r}")
    return workers


def _call(fn, shared, item, seed, slot):
    return fn(shared, item, seed, slot)


class Executor:
    """Runs ``fn`` over items; subclasses say where (see the module docstring).

    Attributes:
        workers: how many items may run at once.
    """

    workers: int = 1

    # --- the one scheduling loop ----------------------------------------------------
    def map(self, fn: Callable, items: Sequence, *, shared: Any = None, seed: int = 0, timeout: float | None = None,
            start: float | None = None, weights: Sequence[float] | None = None,
            on_done: Callable[[int, Any], None] | None = None,
            on_start: Callable[[], None] | None = None) -> list:
        """``[fn(shared, item, seed, slot) for item in items]``, spread over the workers.

        Args:
            fn: a module-level function ``(shared, item, seed, slot) -> result``.
            items: the work, one item per call.
            shared: the context every call needs (sent once per worker).
            seed: passed to every call unchanged.
            timeout: wall-clock seconds for the whole map from ``start``
                (``None``: no limit); shared fairly (see :class:`Slot`).
            start: ``time.perf_counter()`` of the run's start (default: now).
            weights: relative size of each item (default 1 each) for the fair share.
            on_done: called in the calling process with ``(index, result)``
                as each item finishes (in completion order).
            on_start: called once the workers are up, before the first item
                is handed out (start a progress bar's thread here: local
                workers are forked only from a single-threaded caller).

        Returns:
            The results in item order; a :class:`Failed` where the worker died.
        """
        items = list(items)
        n = len(items)
        w = [1.0] * n if weights is None else [max(float(x), 0.0) for x in weights]
        if len(w) != n:
            raise ValueError(f"{n} items but {len(w)} weights")
        t0 = time.perf_counter() if start is None else start
        deadline = None if timeout is None else t0 + float(timeout)
        out: list[Any] = [None] * n
        width = max(1, min(self.workers, n))

        pending = [sum(w)]  # the weight not yet dispatched
        promised: dict[int, float] = {}  # in flight: when its slot ends (perf_counter)

        def slot(i: int) -> Slot:
            if deadline is None:
                return Slot()
            now = time.perf_counter()
            left = max(deadline - now, 0.0)
            # the workers' time left, less what the items in flight were promised, shared by the
            # items not dispatched yet: an item in flight counts for its remaining time, not a full
            # share, so no worker idles at the end while another still has items to run
            free = left * width - sum(max(end - now, 0.0) for end in promised.values())
            share = max(free, 0.0) * w[i] / pending[0] if pending[0] > 0 else left
            pending[0] -= w[i]
            return Slot(min(left, share), left)

        def finish(i: int, r: Any) -> None:
            out[i] = r
            promised.pop(i, None)
            if on_done is not None:
                on_done(i, r)

        if width == 1 or self.workers == 1 and not self._remote_always():
            if on_start is not None:
                on_start()
            for i, item in enumerate(items):  # in order, in this process
                finish(i, fn(shared, item, seed, slot(i)))
            return out
        todo = sorted(range(n), key=lambda i: -w[i])  # the biggest first (stable): a shorter makespan
        with self._session(fn, shared) as run:
            if on_start is not None:
                on_start()
            while todo or run.in_flight():
                while todo and run.in_flight() < width:
                    i = todo.pop(0)
                    s = slot(i)
                    if s.expired:  # no time left: it only reports its timeout, here
                        finish(i, fn(shared, items[i], seed, s))
                    else:
                        promised[i] = time.perf_counter() + float(s.item_s or 0.0)
                        run.submit(i, items[i], seed, s)
                if run.in_flight():
                    for i, r in run.wait():
                        finish(i, r)
        return out

    def _remote_always(self) -> bool:
        return False

    def _session(self, fn, shared):  # pragma: no cover - subclasses
        raise NotImplementedError

    def close(self) -> None:
        """Release the workers (idempotent)."""

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- local processes ----------------------------------------------------------------------
_SHARED: list = [None]


def _init_local(shared) -> None:
    """Pool initializer: keep the shared context; BLAS to one thread (one item per core)."""
    _SHARED[0] = shared
    from fearl.allocator import tune_malloc

    tune_malloc()
    try:
        import numpy  # noqa: F401 -- load BLAS before limiting it
        import threadpoolctl

        threadpoolctl.threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        pass


def _noop() -> None:
    return None


def _run_local(fn, item, seed, slot):
    return fn(_SHARED[0], item, seed, slot)


def start_method() -> str:
    """How local workers start: ``"fork"`` from a single-threaded process where the OS has it, else ``"spawn"``.

    A forked worker starts in milliseconds with every module already imported
    and never re-runs the caller's ``__main__`` (a script without an
    ``if __name__ == "__main__":`` guard works); forking a process that runs
    other threads (a progress bar, onnxruntime) can deadlock, so then the
    workers are spawned (FEARL's own short-lived threads, :data:`TRANSIENT_THREAD`,
    are first waited for, up to 1 s) (fresh interpreters; the caller's script must then
    have the guard, as every ``multiprocessing`` program).
    """
    import multiprocessing
    import threading

    end = time.perf_counter() + 1.0
    for t in threading.enumerate():  # a just-cancelled raced MILP thread ends at HiGHS's next check
        if t.name.startswith(TRANSIENT_THREAD) and t is not threading.current_thread():
            t.join(max(0.0, end - time.perf_counter()))
    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


class _LocalSession:
    def __init__(self, ex: "LocalExecutor", fn, shared) -> None:
        self.ex, self.fn, self.shared = ex, fn, shared
        self.pool = None
        self.futures: dict = {}

    def __enter__(self) -> "_LocalSession":
        self._new_pool()
        return self

    def _started(self) -> None:
        """Start the workers now (a forked pool starts them all at its first task)."""
        self.pool.submit(_noop).result()

    def __exit__(self, *exc) -> None:
        if self.pool is not None:
            procs = list((getattr(self.pool, "_processes", None) or {}).values())
            self.pool.shutdown(wait=exc[0] is None, cancel_futures=True)
            if exc[0] is not None:
                _kill(procs)

    def _new_pool(self) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.pool = ProcessPoolExecutor(max_workers=self.ex.workers,
                                        mp_context=multiprocessing.get_context(start_method()),
                                        initializer=_init_local, initargs=(self.shared,))
        self._started()

    def in_flight(self) -> int:
        return len(self.futures)

    def submit(self, i, item, seed, slot) -> None:
        self.futures[self.pool.submit(_run_local, self.fn, item, seed, slot)] = i

    def wait(self):
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        done, _ = wait(list(self.futures), return_when=FIRST_COMPLETED)
        out = []
        broken = False
        for f in done:
            i = self.futures.pop(f)
            try:
                out.append((i, f.result()))
            except BrokenProcessPool as exc:
                broken = True
                out.append((i, Failed(f"worker process died: {exc}")))
        if broken:  # every item in flight is lost with the pool; the rest go to a fresh one
            for f, i in list(self.futures.items()):
                out.append((i, Failed("worker process died (the pool broke while this item ran)")))
            self.futures.clear()
            self.pool.shutdown(wait=False, cancel_futures=True)
            self._new_pool()
        return out


def _kill(procs) -> None:
    """Stop a pool's processes now (after an error or an interrupt in the caller)."""
    for p in procs:
        try:
            p.kill()
        except Exception:  # noqa: BLE001 -- already gone
            pass


class LocalExecutor(Executor):
    """``workers`` local processes (started per :meth:`map`); ``workers=1`` runs in the calling process.

    Args:
        workers: >= 1 (default: :func:`default_workers`).
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = check_workers(workers) or default_workers()

    def _session(self, fn, shared):
        return _LocalSession(self, fn, shared)

    def __repr__(self) -> str:
        return f"LocalExecutor(workers={self.workers})"


# --- Ray ------------------------------------------------------------------------------------
def _import_ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray needs Ray: pip install 'fearl[distributed]' (ray==" + RAY_VERSION + ")") from None
    return ray


def _run_ray(fn, shared, item, seed, slot):
    from fearl.allocator import tune_malloc

    tune_malloc()  # once per worker process
    return fn(shared, item, seed, slot)


class _RaySession:
    def __init__(self, ex: "RayExecutor", fn, shared) -> None:
        self.ex, self.fn = ex, fn
        self.shared_ref = ex.ray.put(shared)
        self.refs: dict = {}

    def __enter__(self) -> "_RaySession":
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is not None:
            for ref in self.refs:
                try:
                    self.ex.ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001 -- already finished
                    pass

    def in_flight(self) -> int:
        return len(self.refs)

    def submit(self, i, item, seed, slot) -> None:
        self.refs[self.ex.task.remote(self.fn, self.shared_ref, item, seed, slot)] = i

    def wait(self):
        ray = self.ex.ray
        done, _ = ray.wait(list(self.refs), num_returns=1)
        out = []
        for ref in done:
            i = self.refs.pop(ref)
            try:
                out.append((i, ray.get(ref)))
            except ray.exceptions.RayTaskError as exc:  # fn raised: the same error as in one process
                cause = getattr(exc, "cause", None)
                raise (cause if isinstance(cause, BaseException) else exc) from None
            except ray.exceptions.RayError as exc:  # the worker or its node died
                out.append((i, Failed(f"Ray worker failed: {type(exc).__name__}: {str(exc).splitlines()[0]}")))
        return out


class RayExecutor(Executor):
    """Ray tasks (one CPU each) on the cluster at ``address``.

    Args:
        address: ``"auto"`` (the cluster this machine belongs to, ``ray start``),
            ``"local"`` (a private local cluster started here), or a Ray
            address (``"host:6379"``, ``"ray://host:10001"``).  When Ray is
            already initialised in this process (e.g. a test's
            ``ray.init(num_cpus=2)``), that session is used.
        workers: items in flight at once (default: the cluster's CPUs).

    Raises:
        ConfigError: Ray is not installed, or the cluster cannot be reached.
    """

    def __init__(self, address: str, workers: int | None = None) -> None:
        ray = _import_ray()
        self.ray = ray
        self.address = address
        self._owned = False
        if not ray.is_initialized():
            try:
                ray.init(address=None if address == "local" else address, log_to_driver=False,
                         include_dashboard=False, configure_logging=False,
                         **({"num_cpus": workers} if address == "local" and workers else {}))
            except Exception as exc:  # noqa: BLE001 -- ConnectionError, ValueError, RuntimeError...
                raise ConfigError(f"--ray {address}: cannot connect: {type(exc).__name__}: {exc}") from None
            self._owned = True
        cpus = int(ray.cluster_resources().get("CPU", 1)) or 1
        self.workers = check_workers(workers) or max(1, cpus)
        self.task = ray.remote(num_cpus=1, max_retries=0)(_run_ray)

    def _remote_always(self) -> bool:
        return True  # even --workers 1 sends the work to the cluster

    def _session(self, fn, shared):
        return _RaySession(self, fn, shared)

    def close(self) -> None:
        if self._owned and self.ray.is_initialized():
            self.ray.shutdown()
            self._owned = False

    def __repr__(self) -> str:
        return f"RayExecutor({self.address!r}, workers={self.workers})"


def executor(workers: int | None = 1, ray: str | None = None) -> Executor:
    """The executor for ``workers`` local processes, or for the Ray cluster at ``ray``.

    Args:
        workers: >= 1; ``None``: one per core (:func:`default_workers`), or
            with ``ray`` the cluster's CPUs.
        ray: a Ray address (see :class:`RayExecutor`) or ``None``.

    Raises:
        ConfigError: ``workers`` < 1 or not an integer; Ray missing or unreachable.
    """
    check_workers(workers)
    if ray is not None:
        if not isinstance(ray, str) or not ray.strip():
            raise ConfigError(f"ray must be a Ray address, 'auto' or 'local', got {ray!r}")
        return RayExecutor(ray.strip(), workers)
    return LocalExecutor(workers)
