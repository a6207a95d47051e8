"""fearl.box.Box: equality and hashing agree."""

from __future__ import annotations

import numpy as np

from fearl.box import Box


def test_regression_equal_boxes_hash_alike_whatever_the_sign_of_zero():
    a, b = Box(np.array([-0.0, 1.0]), np.array([0.0, 2.0])), Box(np.array([0.0, 1.0]), np.array([-0.0, 2.0]))
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
