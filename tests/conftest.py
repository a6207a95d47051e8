import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("FEARL_SHARED", ROOT.parent / "shared"))
VNNCOMP = SHARED / "bench" / "vnncomp"


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def vnncomp_dir():
    if not VNNCOMP.is_dir():
        pytest.skip(f"VNN-COMP kit not found at {VNNCOMP}")
    return VNNCOMP
