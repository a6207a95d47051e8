"""The one harness every script in ``benchmarks/`` writes its results through.

Each result file records what produced it: the benchmark name, the command
line arguments, the FEARL and solver library versions
(:func:`fearl.versions.versions`), the machine (CPU count, platform, load
average at start and end) and the wall time, so that figures quoted in the docs
can be traced to a machine and a state of the code::

    from fearl.bench import BenchRun

    run = BenchRun("bounds", args)           # args: an argparse Namespace or a dict
    ...                                       # measure
    run.write(path, results=rows, n=args.n)   # benchmark metadata + payload -> JSON
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

from fearl.versions import versions

__all__ = ["BenchRun", "machine", "load_avg", "RESULTS_SCHEMA"]

#: Version of the metadata block written by :meth:`BenchRun.report`.
RESULTS_SCHEMA = 1


def load_avg() -> list[float] | None:
    """1, 5 and 15 minute load averages, or ``None`` where the OS has none."""
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


def machine() -> dict[str, Any]:
    """The machine a benchmark ran on (no personal data: no host or user name)."""
    return {
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
    }


def _jsonable_args(args: Any) -> dict[str, Any]:
    if args is None:
        return {}
    items = vars(args) if not isinstance(args, Mapping) else args
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in items.items()}


class BenchRun:
    """One benchmark run: started on construction, reported by :meth:`report` / :meth:`write`.

    Args:
        name: the benchmark's name (``"bounds"``, ``"vnncomp"``, ...).
        args: its options (argparse ``Namespace`` or mapping), recorded as given.
    """

    def __init__(self, name: str, args: Any = None) -> None:
        from fearl.allocator import tune_malloc

        self.malloc_tuned = tune_malloc()  # as the CLI runs: recorded in the report
        self.name = name
        self.args = _jsonable_args(args)
        self.started_at = datetime.now(timezone.utc).isoformat(timespec="seconds")
        self._t0 = time.perf_counter()
        self._load_start = load_avg()

    def report(self, **payload: Any) -> dict[str, Any]:
        """Metadata (``benchmark``, ``schema``, ``started_at``, ``seconds``, ``argv``,
        ``args``, ``versions``, ``machine``) followed by ``payload``."""
        meta = {
            "benchmark": self.name,
            "schema": RESULTS_SCHEMA,
            "started_at": self.started_at,
            "seconds": round(time.perf_counter() - self._t0, 3),
            "argv": sys.argv[1:],
            "args": self.args,
            "versions": versions(),
            "machine": machine() | {"load_avg_start": self._load_start, "load_avg_end": load_avg(),
                                    "malloc_tuned": self.malloc_tuned},
        }
        clash = sorted(set(meta) & set(payload))
        if clash:
            raise ValueError(f"benchmark payload uses reserved keys: {', '.join(clash)}")
        return meta | payload

    def write(self, path: str | os.PathLike, **payload: Any) -> Path:
        """Write :meth:`report` as JSON to ``path`` (folders created); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.report(**payload), indent=2, default=_default) + "\n")
        print(f"wrote {path}")
        return path


def _default(o: Any) -> Any:
    if hasattr(o, "tolist"):  # numpy scalars / arrays
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")
