"""Solver tests run with numpy floating-point warnings turned into errors.

An overflow or an invalid operation inside a solver is a soundness hazard (an
``inf`` bound can "prove" anything); it must be guarded, not leak a warning.
Underflow is harmless here (absolute error below the ``1e-11`` allowance).
"""

import numpy as np
import pytest


@pytest.fixture(autouse=True)
def _fp_errors_raise():
    with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
        yield
