"""glibc heap thresholds (fearl.allocator.tune_malloc): set once, opt-out, and they change where big blocks live."""

import os
import subprocess
import sys
import textwrap

import pytest

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")

PROBE = textwrap.dedent("""
    import ctypes, sys
    import numpy as np
    from fearl.allocator import tune_malloc
    tuned = tune_malloc() if sys.argv[1] == "tune" else False

    class Info(ctypes.Structure):  # glibc's struct mallinfo2
        _fields_ = [(n, ctypes.c_size_t) for n in
                    ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                     "keepcost")]
    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = Info
    a = np.ones(20 << 17)  # 20 MB: above the default mmap threshold, below the tuned one
    mapped = libc.mallinfo2().hblkhd
    del a
    kept = libc.mallinfo2().fordblks  # free bytes the heap kept after the block was freed
    print(tuned, mapped >= 20 << 20, kept >= 20 << 20)
""")


def _probe(mode: str, **env) -> list[str]:
    e = {k: v for k, v in os.environ.items() if not k.startswith(("MALLOC_", "FEARL_MALLOC"))} | env
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, env=e, check=True)
    return out.stdout.split()


@linux
def test_tuned_thresholds_keep_big_blocks_on_the_heap():
    # default: a 20 MB array is its own mmap and goes back to the OS when freed
    assert _probe("plain") == ["False", "True", "False"]
    # tuned: it comes from the heap and stays mapped for the next one (no page faults to refill it)
    assert _probe("tune") == ["True", "False", "True"]


@linux
def test_opt_out_and_the_users_own_settings_win():
    assert _probe("tune", FEARL_MALLOC_TUNE="0")[0] == "False"
    assert _probe("tune", MALLOC_TRIM_THRESHOLD_="131072")[0] == "False"


def test_tune_malloc_is_idempotent():
    from fearl.allocator import tune_malloc

    assert tune_malloc() == tune_malloc()


def test_import_fearl_leaves_the_allocator_alone():
    code = "import fearl, fearl.solvers.bab, fearl.certify; import fearl.allocator as a; print(a._DONE)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
