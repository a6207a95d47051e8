import math
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fearl.box import Box
from fearl.certify.measure import check_partition, disjoint_pieces, measure_dim, measure_in, union_measure

from box_oracle import partition_oracle as _oracle


coord = st.integers(0, 8).map(lambda i: i / 4)


@st.composite
def boxes2(draw, n_max=6, degenerate=True):
    n = draw(st.integers(1, n_max))
    out = []
    for _ in range(n):
        a, b = sorted(draw(st.tuples(coord, coord)))
        c, d = sorted(draw(st.tuples(coord, coord)))
        if not degenerate and (a == b or c == d):
            b, d = max(b, a + 0.25), max(d, c + 0.25)
        out.append(Box([a, c], [b, d]))
    return out


@settings(max_examples=150, deadline=None)
@given(boxes2(), boxes2(n_max=1, degenerate=True))
def test_check_partition_matches_brute_force(boxes, target):
    target = target[0]
    L = np.stack([b.lo for b in boxes])
    H = np.stack([b.hi for b in boxes])
    chk = check_partition(target, L, H, limit=100)
    covered, pairs = _oracle(target, boxes)
    assert (chk.gap is None) == covered
    if chk.gap is not None:
        assert target.contains(chk.gap) and not any(b.contains(chk.gap) for b in boxes)
    # every reported pair really overlaps in positive measure inside the target; none missed entirely
    assert set(chk.overlaps) <= pairs
    if covered:
        assert bool(chk.overlaps) == bool(pairs)


@settings(max_examples=100, deadline=None)
@given(boxes2())
def test_disjoint_pieces_keep_the_union_and_overlap_in_null_sets(boxes):
    pieces = disjoint_pieces(boxes)
    P = [q for _, q in pieces]
    for i, q in pieces:
        assert np.all(q.lo >= boxes[i].lo) and np.all(q.hi <= boxes[i].hi)
    for b in boxes:  # the union is unchanged
        assert check_partition(b, np.stack([q.lo for q in P]), np.stack([q.hi for q in P]), overlaps=False).gap is None
    k = measure_dim(boxes)
    bb = Box(np.zeros(2), 2 * np.ones(2))
    if k == 2:
        _, pairs = _oracle(bb, P)
        assert not pairs
    assert union_measure(P, k) == pytest.approx(union_measure(boxes, k))
    assert sum(measure_in(q, k) for q in P) == pytest.approx(union_measure(boxes, k))


def test_measure_in_gives_lower_dimensional_boxes_no_measure():
    assert measure_in(Box([0, 0], [2, 3]), 2) == 6.0
    assert measure_in(Box([1, 1], [1, 1]), 2) == 0.0  # a point next to a box carries nothing
    assert measure_in(Box([0.3, 0], [0.3, 2]), 2) == 0.0
    assert measure_in(Box([0.3, 0], [0.3, 2]), 1) == 2.0  # every box pins s_x: measured over the free side
    assert measure_in(Box([1, 1], [1, 1]), 0) == 1.0  # counting measure on points


def test_union_measure_counts_overlaps_once():
    a, b = Box([0, 0], [0.6, 1]), Box([0.4, 0], [1, 1])
    assert union_measure([a, b]) == pytest.approx(1.0)  # the sum over disjuncts would say 1.2
    assert union_measure([a, Box([0.9, 0.9], [0.9, 0.9])]) == pytest.approx(0.6)
    # pinned boxes in different flats add, in the same flat they are united
    assert union_measure([Box([0.3, 0], [0.3, 2]), Box([0.3, 1], [0.3, 3])]) == pytest.approx(3.0)
    assert union_measure([Box([0.3, 0], [0.3, 2]), Box([0.4, 1], [0.4, 3])]) == pytest.approx(4.0)
    assert union_measure([Box([1, 1], [1, 1]), Box([1, 1], [1, 1]), Box([2, 1], [2, 1])]) == 2.0


def test_disjoint_pieces_leave_disjoint_boxes_alone_and_drop_contained_points():
    a, b = Box([0, 0], [0.5, 1]), Box([0.5, 0], [1, 1])
    assert [q for _, q in disjoint_pieces([a, b])] == [a, b]
    pieces = disjoint_pieces([Box([0.2, 0.2], [0.2, 0.2]), Box([0, 0], [1, 1]), Box([2, 2], [2, 2])])
    assert [i for i, _ in pieces] == [1, 2]
    pieces = disjoint_pieces([Box([0, 0], [0.6, 1]), Box([0.4, 0], [1, 1])])
    assert [q for _, q in pieces] == [Box([0, 0], [0.6, 1]), Box([0.6, 0], [1, 1])]


def test_check_partition_retraces_a_large_split_tree_quickly():
    rng = np.random.default_rng(0)

    def split(lo, hi, depth):
        if depth == 0 or rng.random() < 0.1:
            return [(lo, hi)]
        j = rng.integers(len(lo))
        t = lo[j] + rng.random() * (hi[j] - lo[j])
        h, l_ = hi.copy(), lo.copy()
        h[j], l_[j] = t, t
        return split(lo, h, depth - 1) + split(l_, hi, depth - 1)

    leaves = split(np.zeros(6), np.ones(6), 11)
    L = np.array([a for a, _ in leaves])
    H = np.array([b for _, b in leaves])
    T = Box(np.zeros(6), np.ones(6))
    assert check_partition(T, L, H).gap is None and not check_partition(T, L, H).overlaps
    i = int(np.flatnonzero((L[:, 0] > 0) & (L[:, 0] < H[:, 0]))[0])
    L2 = L.copy()
    L2[i, 0] = np.nextafter(L[i, 0], 2.0)  # one ulp of the real line left uncovered
    assert check_partition(T, L2, H).gap is not None
    i = int(np.flatnonzero(H[:, 0] < 1)[0])
    H2 = H.copy()
    H2[i, 0] += 1e-12  # grown into its neighbour
    r = check_partition(T, L, H2)
    assert r.gap is None and any(i in pair for pair in r.overlaps)


def test_batched_measures_are_the_same_floats_as_one_by_one():
    from fearl.certify.measure import measure_in, measures_in

    rng = np.random.default_rng(0)
    lo = rng.random((300, 11))
    hi = lo + rng.random((300, 11)) * 1e-3
    hi[::7, 3] = lo[::7, 3]  # pinned sides: a lower-dimensional box, measure 0 in 11-D
    hi[::11, 0] = lo[::11, 0] - 1.0  # empty boxes
    boxes = [Box(a, b) for a, b in zip(lo, hi)]
    for k in (11, 10, 0):
        assert measures_in(boxes, k) == [measure_in(b, k) for b in boxes]
    assert measures_in([], 3) == []
    mixed = [Box([0.0], [0.5]), Box([0.0, 0.0], [0.5, 0.5])]
    assert measures_in(mixed, 1) == [measure_in(b, 1) for b in mixed]


def test_regression_flats_pinned_at_minus_zero_and_zero_are_one_flat():
    """Fourteenth pass: ``union_measure`` keyed each flat by the bytes of its pinned coordinates, so
    ``s_2 = -0.0`` and ``s_2 = 0`` (the same set) were measured apart: a union of measure 1.0 measured
    1.2, and certifying a spec that wrote the pinned value both ways (``(option allow-vacuous)``, or a
    Property built in Python) raised "a shard lost part of its region"."""
    from fearl.certify import certify
    from fearl.nn.network import Network
    from fearl.spec.property import Property, UnsafeSet

    a, b = Box([0.0, 0.0], [0.6, 0.0]), Box([0.4, -0.0], [1.0, -0.0])
    assert union_measure([a, b]) == pytest.approx(1.0)
    assert union_measure([a, Box([0.0, -0.0], [0.6, -0.0])]) == pytest.approx(0.6)
    net = Network.from_layers([(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([0.0, 0.1])),
                               (np.array([[1.0, -1.0], [0.0, 0.0]]), np.array([0.0, 5.0]))])
    from certify_nets import spec_of

    prop = Property("p", (a, b), Box(np.zeros(0), np.zeros(0)), UnsafeSet.from_forbidden_actions([0], 2))
    cert = certify(net, spec_of(net, prop), "enumerate", config={"max_depth": 3}, timeout=20)
    pc = cert.properties[0]
    assert pc.region_volume == pytest.approx(1.0)
    assert math.isclose(pc.certified_share + pc.refuted_share + pc.undecided_share, 1.0)
