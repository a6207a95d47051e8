import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.box import Box
from fearl.shield.index import EMPTY, FULL, MIXED, BoxSetIndex, Grid

# coordinates on a coarse lattice so that boxes share faces and points hit corners exactly
coord = st.integers(0, 16).map(lambda i: i / 16)


@st.composite
def box_sets(draw, max_d=3):
    d = draw(st.integers(1, max_d))
    n = draw(st.integers(0, 12))
    los, his = [], []
    for _ in range(n):
        a = np.array([draw(coord) for _ in range(d)])
        b = np.array([draw(coord) for _ in range(d)])
        los.append(np.minimum(a, b))
        his.append(np.maximum(a, b))  # degenerate (flat) boxes allowed
    lo = np.array(los).reshape(-1, d)
    hi = np.array(his).reshape(-1, d)
    pts = np.array([[draw(st.integers(-2, 18).map(lambda i: i / 16)) for _ in range(d)] for _ in range(30)])
    return d, lo, hi, pts


def _brute(lo, hi, x):
    if not len(lo):
        return np.zeros(len(x), bool)
    return np.any(np.all((x[:, None] >= lo[None]) & (x[:, None] <= hi[None]), axis=2), axis=1)


@settings(max_examples=80, deadline=None)
@given(box_sets(), st.sampled_from([4, 64, 1 << 18]))
def test_index_agrees_with_brute_force(data, max_cells):
    d, lo, hi, pts = data
    rng = np.random.default_rng(0)
    pts = np.concatenate([pts, rng.uniform(-0.1, 1.1, (50, d)), lo, hi])  # corners too
    grid = Grid.build(Box(np.zeros(d), np.ones(d)), [(lo, hi)], max_cells=max_cells)
    ix = BoxSetIndex((lo, hi), grid)
    assert np.array_equal(ix.contains(pts), _brute(lo, hi, pts))
    assert np.array_equal(ix.contains_brute(pts), _brute(lo, hi, pts))
    for p in pts[:10]:  # single-point form
        assert ix.contains(p) == _brute(lo, hi, p[None])[0]


def test_all_boundaries_become_edges_so_no_cell_is_mixed():
    lo = np.array([[0.0, 0.0], [0.5, 0.25]])
    hi = np.array([[0.5, 1.0], [1.0, 0.75]])
    grid = Grid.build(Box([0, 0], [1, 1]), [(lo, hi)])
    ix = BoxSetIndex((lo, hi), grid)
    assert ix.stats()["mixed"] == 0
    assert grid.edges[0].tolist() == [0.0, 0.5, 1.0]
    assert grid.edges[1].tolist() == [0.0, 0.25, 0.75, 1.0]
    # the shared face x = 0.5 belongs to both closed boxes; (0.5, 0.9) only to the first
    assert ix.contains([[0.5, 0.5], [0.5, 0.9], [0.75, 0.9], [0.75, 0.75]]).tolist() == [True, True, False, True]


def test_coarse_grid_keeps_exactness_through_mixed_cells():
    rng = np.random.default_rng(1)
    lo = rng.uniform(0, 0.9, (500, 2))
    hi = lo + rng.uniform(0, 0.1, (500, 2))
    grid = Grid.build(Box([0, 0], [1, 1]), [(lo, hi)], max_cells=400)
    assert grid.n_cells <= 400
    ix = BoxSetIndex((lo, hi), grid)
    assert ix.stats()["mixed"] > 0
    x = rng.uniform(0, 1, (5000, 2))
    assert np.array_equal(ix.contains(x), ix.contains_brute(x))


def test_python_and_numpy_cell_indices_agree():
    grid = Grid.build(Box([0, 0], [1, 1]), [(np.array([[0.1, 0.3]]), np.array([[0.6, 0.3]]))])
    vals = np.array([0.0, 0.05, 0.1, 0.3, 0.6, 0.99, 1.0])
    for k in range(2):
        assert grid.axis_index(k, vals).tolist() == [grid.axis_index_py(k, float(v)) for v in vals]


def test_points_outside_domain_and_nan_are_not_members():
    lo, hi = np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]])
    ix = BoxSetIndex((lo, hi), Grid.build(Box([0, 0], [1, 1]), [(lo, hi)]))
    assert ix.contains([[1.0, 1.0], [1.0 + 1e-12, 0.5], [np.nan, 0.5]]).tolist() == [True, False, False]
    assert set(np.unique(ix.state)) <= {EMPTY, FULL, MIXED}


def test_box_outside_grid_domain_is_rejected():
    grid = Grid.build(Box([0], [1]))
    with pytest.raises(ValueError):
        BoxSetIndex((np.array([[0.5]]), np.array([[1.5]])), grid)


@settings(max_examples=60, deadline=None)
@given(box_sets(max_d=4))
def test_box_tree_vectorised_and_python_queries_agree_with_brute_force(data):
    from fearl.shield.index import BoxTree

    d, lo, hi, pts = data
    pts = np.concatenate([pts, lo, hi, (lo + hi) / 2]) if len(lo) else pts
    tree = BoxTree(lo, hi, leaf=1)  # tiny leaves: many cuts, many ties at cut values
    ref = _brute(lo, hi, pts)
    assert np.array_equal(tree.contains(pts), ref)
    assert [tree.contains_py(p.tolist()) for p in pts] == ref.tolist()
