"""Sound bound propagation: IBP, CROWN-IBP, CROWN (fearl.solvers.bounds)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fearl.box import Box
from fearl.errors import ConfigError
from fearl.nn.network import Network
from fearl.result import GuaranteeKind, Status
from fearl.solvers import bounds as bd
from fearl.solvers.query import Query
from fearl.spec.property import Polytope, UnsafeSet


def relu_net():
    """y0 = relu(x) - 0.5, y1 = 0 on one input."""
    return Network.from_layers([(np.array([[1.0]]), np.array([0.0])), (np.array([[1.0], [0.0]]), np.array([-0.5, 0.0]))])


def random_boxes(rng, n_in, B, width=0.5):
    c = rng.uniform(-1, 1, (B, n_in))
    r = rng.uniform(0, width, (B, n_in))
    return c - r, c + r


def test_hand_checked_ibp_and_crown():
    net = relu_net()
    for f in (bd.interval_bounds, bd.crown_layer_bounds):
        (l0, u0), (l1, u1) = f(net, np.array([[-1.0]]), np.array([[1.0]]))
        assert l0[0, 0] == pytest.approx(-1.0) and u0[0, 0] == pytest.approx(1.0)
        # relu(x) in [0, 1] -> y0 in [-0.5, 0.5]
        assert l1[0, 0] == pytest.approx(-0.5, abs=1e-9) and u1[0, 0] == pytest.approx(0.5, abs=1e-9)
        assert l1[0, 1] <= 0.0 <= u1[0, 1]


def test_hand_checked_prove_safe():
    net = relu_net()
    forb0 = UnsafeSet.from_forbidden_actions([0], 2)  # unsafe iff y0 >= y1 iff relu(x) >= 0.5
    lo = np.array([[-1.0], [-1.0], [0.6]])
    hi = np.array([[0.4], [0.5], [0.9]])
    # [-1, .4]: y0 <= -0.1 < 0 safe; [-1, .5]: y0 = 0 = y1 at x=.5 is a tie (unsafe); [.6, .9] unsafe
    assert bd.prove_safe(net, lo, hi, forb0).tolist() == [True, False, False]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), sizes=st.sampled_from([[2, 4, 2], [3, 8, 8, 3], [5, 6, 6, 6, 4], [1, 3, 1]]))
def test_sampled_points_never_leave_bounds(seed, sizes):
    rng = np.random.default_rng(seed)
    net = Network.random(sizes, seed)
    lo, hi = random_boxes(rng, sizes[0], 16)
    lo[:, 0] = hi[:, 0]  # a degenerate side
    x = lo[:, None, :] + rng.random((16, 50, sizes[0])) * (hi - lo)[:, None, :]
    x[:, 0] = lo  # a corner
    pre = net.pre_activations(x.reshape(-1, sizes[0]))
    ib = bd.interval_bounds(net, lo, hi)
    cr = bd.crown_layer_bounds(net, lo, hi)
    for k, z in enumerate(pre):
        z = z.reshape(16, 50, -1)
        for l, u in (ib[k], cr[k]):
            assert np.all(z >= l[:, None, :]) and np.all(z <= u[:, None, :])
        # CROWN is intersected with IBP: never looser
        assert np.all(cr[k][0] >= ib[k][0]) and np.all(cr[k][1] <= ib[k][1])
    C = rng.normal(size=(3, sizes[-1]))
    lb = bd.linear_lower_bounds(net, lo, hi, C)
    y = pre[-1].reshape(16, 50, -1)
    assert np.all(np.einsum("bpo,mo->bpm", y, C) >= lb[:, None, :])
    Cb = rng.normal(size=(16, 2, sizes[-1]))  # per-box coefficients
    lbb = bd.linear_lower_bounds(net, lo, hi, Cb)
    assert np.all(np.einsum("bpo,bmo->bpm", y, Cb) >= lbb[:, None, :])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), method=st.sampled_from(["ibp", "crown-ibp", "crown"]))
def test_proved_boxes_contain_no_unsafe_sample(seed, method):
    rng = np.random.default_rng(seed)
    net = Network.random([3, 8, 8, 3], seed)
    unsafe = UnsafeSet.from_forbidden_actions([int(rng.integers(3))], 3)
    lo, hi = random_boxes(rng, 3, 64, width=0.2)
    proved = bd.prove_safe(net, lo, hi, unsafe, method=method)
    x = lo[:, None, :] + rng.random((64, 200, 3)) * (hi - lo)[:, None, :]
    bad = unsafe.contains(net.forward(x.reshape(-1, 3))).reshape(64, 200).any(axis=1)
    assert not np.any(proved & bad)


def test_methods_are_ordered_and_crown_proves_more():
    rng = np.random.default_rng(3)
    net = Network.random([4, 16, 16, 3], 3)
    unsafe = UnsafeSet.from_forbidden_actions([0], 3)
    lo, hi = random_boxes(rng, 4, 3000, width=0.15)
    p = {m: bd.prove_safe(net, lo, hi, unsafe, method=m) for m in ("ibp", "crown-ibp", "crown")}
    # the cascade: whatever a cheaper method proves, "crown" proves
    assert np.all(p["crown"] >= p["crown-ibp"]) and np.all(p["crown-ibp"] >= p["ibp"])
    assert p["crown"].sum() > p["ibp"].sum()


def test_degenerate_box_bounds_are_tight():
    rng = np.random.default_rng(1)
    net = Network.random([5, 10, 10, 2], 1)
    x = rng.uniform(-1, 1, (7, 5))
    cr = bd.crown_layer_bounds(net, x, x)
    for (l, u), z in zip(cr, net.pre_activations(x)):
        assert np.all(u - l < 1e-8)
        assert np.all((l <= z) & (z <= u))


def test_ties_are_never_proved_safe():
    # both outputs are the same function: argmax is always a tie
    w = np.array([[1.0, -2.0], [0.5, 1.0]])
    net = Network.from_layers([(w, np.zeros(2)), (np.array([[1.0, 1.0], [1.0, 1.0]]), np.zeros(2))])
    unsafe = UnsafeSet.from_forbidden_actions([1], 2)
    assert not bd.prove_safe(net, np.array([[0.0, 0.0]]), np.array([[1.0, 1.0]]), unsafe)[0]
    assert not bd.prove_safe(net, np.array([[0.3, 0.3]]), np.array([[0.3, 0.3]]), unsafe)[0]


def test_empty_box_and_rowless_polytope():
    net = relu_net()
    everything = UnsafeSet((Polytope(np.zeros((0, 2)), np.zeros(0)),), 2)
    assert not bd.prove_safe(net, np.array([[0.0]]), np.array([[1.0]]), everything)[0]
    assert bd.prove_safe(net, np.array([[1.0]]), np.array([[0.0]]), everything)[0]  # empty box


def test_chunking_is_sound_and_deterministic():
    # chunks choose which neurons are back-substituted (those unstable in some box of the
    # chunk), so bounds may differ between chunk sizes; each must be sound and repeatable
    rng = np.random.default_rng(5)
    net = Network.random([3, 8, 8, 3], 5)
    unsafe = UnsafeSet.from_forbidden_actions([0, 2], 3)
    lo, hi = random_boxes(rng, 3, 100, width=0.3)
    x = lo[:, None, :] + rng.random((100, 100, 3)) * (hi - lo)[:, None, :]
    y = net.forward(x.reshape(-1, 3)).reshape(100, 100, 3)
    for chunk in (4096, 7):
        a = bd.margins(net, lo, hi, unsafe, chunk=chunk)
        assert a.shape == (100, 2)
        np.testing.assert_array_equal(a, bd.margins(net, lo, hi, unsafe, chunk=chunk))
        for k, p in enumerate(unsafe.polytopes):
            reached = np.any(p.contains(y.reshape(-1, 3)).reshape(100, 100), axis=1)
            assert not np.any(reached & (a[:, k] > 0))
        for (l, u), z in zip(bd.crown_layer_bounds(net, lo, hi, chunk=chunk), net.pre_activations(x.reshape(-1, 3))):
            z = z.reshape(100, 100, -1)
            assert np.all(z >= l[:, None, :]) and np.all(z <= u[:, None, :])


def test_single_box_1d_input_accepted():
    net = relu_net()
    out = bd.interval_bounds(net, np.array([0.0]), np.array([1.0]))
    assert out[0][0].shape == (1, 1)


def test_decide_backend():
    net = relu_net()
    unsafe = UnsafeSet.from_forbidden_actions([0], 2)
    r = bd.decide(net, Query(Box([-1.0], [0.4]), unsafe))
    assert r.status is Status.HOLDS and r.guarantee.kind is GuaranteeKind.SOUND_INCOMPLETE
    r = bd.decide(net, Query(Box([0.6], [0.9]), unsafe))
    assert r.status is Status.UNKNOWN and r.counterexample is None
    r = bd.decide(net, Query(Box([0.6], [0.9]), unsafe), deadline=0.0)
    assert r.status is Status.TIMEOUT
    r = bd.decide(net, Query(Box([0.0, 0.0], [1.0, 1.0]), unsafe))  # wrong input dim: an error, never HOLDS
    assert r.status is Status.ERROR
    with pytest.raises(ConfigError):
        bd.decide(net, Query(Box([0.0], [1.0]), unsafe), config={"methd": "ibp"})
    r = bd.decide(net, Query(Box([-1.0], [0.4]), unsafe), config={"method": "ibp"})
    assert r.status is Status.HOLDS and r.stats["method"] == "ibp"


class _Limits:
    """A stand-in for threadpoolctl's controller that records what single_blas() asks of it."""

    def __init__(self):
        self.calls = []

    def limit(self, limits, user_api):
        self.calls.append(("limit", limits))
        calls = self.calls

        class _Limiter:
            def restore_original_limits(self):
                calls.append(("restore",))

        return _Limiter()


def test_single_blas_blocks_interleaved_across_threads_restore_once_at_the_end(monkeypatch):
    """Two threads' blocks open and close out of order: one limit at the first, one restore at the last.

    With one threadpoolctl limiter per block (the old code), the first to close restored the
    original thread count while the other block was still open.
    """
    import threading

    fake = _Limits()
    monkeypatch.setattr(bd, "_BLAS_CTL", [fake])
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()
    seen = {}

    def first():
        with bd.single_blas():
            a_in.set()
            b_in.wait(5)
        a_out.set()

    def second():
        a_in.wait(5)
        with bd.single_blas():
            b_in.set()
            a_out.wait(5)
            seen["after the first closed"] = list(fake.calls)

    ts = [threading.Thread(target=first), threading.Thread(target=second)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(10)
    assert seen["after the first closed"] == [("limit", 1)]
    assert fake.calls == [("limit", 1), ("restore",)]


def test_single_blas_in_the_race_thread_leaves_the_setting_alone(monkeypatch):
    import threading

    from fearl.solvers.portfolio import RACE_THREAD

    fake = _Limits()
    monkeypatch.setattr(bd, "_BLAS_CTL", [fake])

    def raced():
        with bd.single_blas():
            pass

    t = threading.Thread(target=raced, name=RACE_THREAD)
    t.start()
    t.join(10)
    assert fake.calls == []
    with bd.single_blas():
        with bd.single_blas():  # nested in one thread: still one limit, one restore
            pass
    assert fake.calls == [("limit", 1), ("restore",)]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), sizes=st.sampled_from([[3, 8, 8, 3], [27, 32, 32, 3], [5, 6, 6, 6, 4]]))
def test_layer_bounds_first_step_in_halves_equals_the_full_product(seed, sizes):
    """Both bounds of a layer's neurons take the first step as ``W (a+s)/2`` and ``|W| (a-s)/2``
    (``pm_rows``); that is the same lower line as the one product over ``[a, s]``, to round-off."""
    rng = np.random.default_rng(seed)
    net = Network.random(sizes, seed)
    lo, hi = random_boxes(rng, sizes[0], 24, width=0.8)
    ib = bd.interval_bounds(net, lo, hi)
    for k in range(1, net.n_layers - 1):
        rows = np.flatnonzero(np.any((ib[k][0] < 0) & (ib[k][1] > 0), axis=0))
        if rows.size == 0:
            continue
        E = np.eye(net.weights[k].shape[0])[rows]
        C = np.vstack([E, -E])
        full, lam_f = bd._backward(net, ib, k, C, lo, hi)
        half, lam_h = bd._backward(net, ib, k, C, lo, hi, pm_rows=rows)
        np.testing.assert_allclose(half, full, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(lam_h, lam_f, rtol=1e-12, atol=1e-12)


def test_layer_bounds_in_sub_batches_agree_and_stay_sound(monkeypatch):
    """``_crown_chunk`` back-substitutes a layer in cache-sized sub-batches: the same bounds up to the
    GEMM's blocking-dependent round-off (covered by the allowance), and sound."""
    rng = np.random.default_rng(3)
    net = Network.random([27, 32, 32, 3], 3)
    lo = np.hstack([rng.uniform(0, 3, (300, 11)), -np.ones((300, 16))])
    hi = np.hstack([lo[:, :11] + 0.05, np.ones((300, 16))])
    whole = bd.crown_layer_bounds(net, lo, hi)
    monkeypatch.setattr(bd, "_LAM_FLOATS", 2 * 32 * 27 * 7)  # sub-batches of 7 boxes
    split = bd.crown_layer_bounds(net, lo, hi)
    x = lo[:, None, :] + rng.random((300, 40, 27)) * (hi - lo)[:, None, :]
    for (l, u), (l2, u2), z in zip(whole, split, net.pre_activations(x.reshape(-1, 27))):
        np.testing.assert_allclose(l2, l, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(u2, u, rtol=1e-12, atol=1e-12)
        z = z.reshape(300, 40, -1)
        assert np.all(z >= l2[:, None, :]) and np.all(z <= u2[:, None, :])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 100_000))
def test_crown_layer_bounds_hold_in_long_double_on_badly_scaled_nets(seed):
    """Weights from 1e-3 to 1e4 per layer, columns that nearly cancel, boxes from 1e-6 to 10 wide: every
    sampled point's and corner's pre-activations, computed in long double, lie inside the CROWN bounds."""
    rng = np.random.default_rng(seed)
    sizes = [int(rng.integers(1, 12))] + [int(rng.integers(1, 40)) for _ in range(int(rng.integers(2, 4)))] + [3]
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        sc = 10.0 ** rng.uniform(-3, 4)
        W = rng.standard_normal((b, a)) * sc
        if rng.random() < 0.5:
            m2 = a // 2
            W[:, 0 : 2 * m2 : 2] = -W[:, 1 : 2 * m2 : 2] * (1 + 1e-12)
        layers.append((W, rng.standard_normal(b) * sc))
    net = Network.from_layers(layers)
    c = rng.uniform(-1, 1, (8, sizes[0])) * 10.0 ** rng.uniform(-2, 2)
    r = rng.uniform(0, 1, (8, sizes[0])) * 10.0 ** rng.uniform(-6, 1)
    lo, hi = c - r, c + r
    cr = bd.crown_layer_bounds(net, lo, hi)
    x = lo[:, None, :] + rng.random((8, 64, sizes[0])) * (hi - lo)[:, None, :]
    corners = np.where(rng.random((8, 64, sizes[0])) < 0.5, lo[:, None, :], hi[:, None, :])
    h = np.concatenate([x, corners], 1).astype(np.longdouble)
    for (W, b), (l, u) in zip(layers, cr):
        z = h @ W.T.astype(np.longdouble) + b.astype(np.longdouble)
        assert np.all(z >= l[:, None, :]) and np.all(z <= u[:, None, :])
        h = np.maximum(z, 0)
