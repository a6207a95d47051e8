"""Audit of the per-point forall-z decisions inside eprove (fearl/certify/forall_z.py, eprove._decide_chunk,
eprove._exact_points, eprove._sample_decide) on hand-built nets whose unsafe z set is a sliver.

Net ``tent(w, c, s0, M)``, inputs ``[s; z]`` (d_s = d_c = 1), outputs ``(y0, y1)``, action 1 forbidden:

    y1 - y0 = w - |z - c| - M * relu(s - s0)

so ``s`` is forall-z UNSAFE iff ``s <= s0 + w / M`` (the violating z are ``|z - c| <= w - M relu(s - s0)``,
a sliver of width <= 2w in Z = [-1, 1]); ties count as unsafe.  Ground truth is this formula, in Fractions.
"""

from fractions import Fraction as F

import numpy as np
import pytest

from fearl.box import Box
from fearl.certify import eprove as ep
from fearl.certify import forall_z as fz
from fearl.certify.configs import EproveConfig
from fearl.nn.network import Network
from fearl.spec.property import Property, UnsafeSet

Z = Box([-1.0], [1.0])
UNSAFE = UnsafeSet.from_forbidden_actions([1], 2)


def tent(w: float, c: float, s0: float = 2.0, M: float = 1.0) -> Network:
    # hidden: h0 = relu(z - c), h1 = relu(c - z), h2 = relu(s - s0)
    W1 = np.array([[0.0, 1.0], [0.0, -1.0], [1.0, 0.0]])
    b1 = np.array([-c, c, -s0])
    W2 = np.array([[0.0, 0.0, 0.0], [-1.0, -1.0, -M]])
    b2 = np.array([0.0, w])
    return Network.from_layers([(W1, b1), (W2, b2)], name="tent")


def truly_unsafe(s: float, w: float, c: float, s0: float, M: float) -> bool:
    """Exact: exists z in [-1,1] with y1 >= y0 (c in Z, so the max is at z = c)."""
    return F(w) - F(M) * max(F(s) - F(s0), F(0)) >= 0


def test_net_is_what_it_says():
    net = tent(1e-7, 0.123456789, 0.5, 10.0)
    x = np.array([[0.2, 0.123456789], [0.2, 0.5], [0.9, 0.123456789]])
    y = net.forward(x) if hasattr(net, "forward") else net(x)
    d = y[:, 1] - y[:, 0]
    assert d[0] >= 0 and d[1] < 0 and d[2] < 0


SLIVERS = [(1e-7, 0.123456789), (1e-9, -0.7071067811865476), (0.0, 0.3141592653589793), (1e-7, 0.0),
           (1e-12, 1.0), (0.0, -1.0)]


@pytest.mark.parametrize("w,c", SLIVERS)
def test_prove_points_never_safe_on_sliver(w, c):
    net = tent(w, c)
    s = np.linspace(-1, 1, 41)[:, None]
    assert not fz.prove_points(net, s, Z, UNSAFE).any()


@pytest.mark.parametrize("rounds", [0, 1, 3, 8, 14])
@pytest.mark.parametrize("w,c", SLIVERS)
def test_split_z_never_safe_on_sliver(w, c, rounds):
    net = tent(w, c)
    s = np.linspace(-1, 1, 9)[:, None]
    sf, bd, zb = fz.split_z_prove(net, s, Z, UNSAFE, rounds=rounds)
    assert not sf.any()
    for i in np.flatnonzero(bd):  # a claimed violation is real
        zz = zb[i, 0]
        assert F(w) - abs(F(zz) - F(c)) >= 0


def test_split_z_budget_exhausted_is_open_not_safe():
    # max_items tiny: the loop stops before proving anything -> open
    net = tent(1e-7, 0.3)
    s = np.zeros((3, 1))
    sf, bd, _ = fz.split_z_prove(net, s, Z, UNSAFE, rounds=10, max_items=2)
    assert not sf.any()
    # a deadline in the past: nothing decided
    sf, bd, _ = fz.split_z_prove(net, s, Z, UNSAFE, rounds=10, deadline=0.0)
    assert not sf.any() and not bd.any()


def test_split_z_mixed_batch_safe_only_where_true():
    # points with s > s0 + w/M are safe for all z; others unsafe (sliver).  Batched together.
    w, c, s0, M = 1e-7, 0.2718281828, 0.0, 1.0
    net = tent(w, c, s0, M)
    s = np.array([[-0.5], [0.0], [5e-8], [1e-7], [1.0000001e-7], [0.25], [0.5], [0.9]])
    sf, bd, _ = fz.split_z_prove(net, s, Z, UNSAFE, rounds=12)
    for i in range(len(s)):
        if truly_unsafe(s[i, 0], w, c, s0, M):
            assert not sf[i], s[i]
    assert sf[-3:].all()  # clearly safe points get proved (z-split is not useless)


@pytest.mark.parametrize("exact", [False, True])
@pytest.mark.parametrize("w,c", SLIVERS[:4])
def test_decide_points_never_safe_on_sliver(w, c, exact):
    net = tent(w, c)
    s = np.linspace(-1, 1, 5)[:, None]
    v = fz.decide_points(net, s, Z, UNSAFE, rng=np.random.default_rng(0), exact=exact, z_rounds=6,
                         point_timeout=2.0)
    assert not v.safe.any()
    for i in np.flatnonzero(v.unsafe):
        assert F(w) - abs(F(v.z[i, 0]) - F(c)) >= 0
    if exact:  # an exact engine should find the sliver
        assert v.unsafe.all(), v.counts


def _cfg(**kw):
    base = dict(n_points=500, rho=0.02, delta=0.99, max_depth=10, sample_from_depth=0)
    base.update(kw)
    return EproveConfig(**base)


@pytest.mark.parametrize("zr", [0, 2, 6])
@pytest.mark.parametrize("w,c", SLIVERS[:3])
def test_decide_chunk_never_safe_on_sliver(w, c, zr):
    net = tent(w, c)
    cfg = _cfg(z_split_rounds=zr, rescue_max=64)
    s = np.random.default_rng(1).random((2 * 20, 1))
    tm = {}
    safe, bad, zw = ep._decide_chunk(net, s, 2, 20, Z, UNSAFE, cfg, np.random.default_rng(2), None, tm)
    assert not safe.any()
    for i in np.flatnonzero(bad):
        assert F(w) - abs(F(zw[i, 0]) - F(c)) >= 0
    assert tm["points"] == 40


def test_exact_points_budget_out_is_open():
    # a deadline already passed: _exact_points must leave points open (not safe)
    net = tent(1e-9, 0.1)
    prop = Property("p", (Box([0.0], [1.0]),), Z, UNSAFE)
    sf = np.zeros(5, dtype=bool)
    bd = np.zeros(5, dtype=bool)
    s = np.linspace(0, 1, 5)[:, None]
    sf2, bd2, zi = ep._exact_points(net, prop, s, sf.copy(), bd.copy(), _cfg(), 0.0, 0, {})
    assert not sf2.any() and not bd2.any() and zi is None


# ---------------------------------------------------------------- whole runs on the sliver net
def _run(net, cfg, seed=0):
    prop = Property("sl", (Box([0.0], [1.0]),), Z, UNSAFE)
    return ep.eprove_property(net, prop, cfg, seed=seed)


def _unsafe_len(lo, hi, thr):
    """Exact length of {s in [lo, hi]: s <= thr}."""
    lo, hi, thr = F(lo), F(hi), F(thr)
    return max(F(0), min(hi, thr) - lo)


CONFIGS = [
    dict(),
    dict(prove_boxes=False),
    dict(z_split_rounds=0),
    dict(exact_boxes="on", exact_from_depth=0, box_timeout=0.5),
    dict(exact_points=0),
    dict(refine="widest"),
]


@pytest.mark.parametrize("kw", CONFIGS, ids=[str(k) for k in CONFIGS])
def test_eprove_sliver_no_false_certificates(kw):
    """Unsafe for all z exactly on s <= s0 + w/M (= 0.5 + 1e-9): no certified box may cover more than rho of it,
    and a PROOF box may not touch it at all."""
    w, c, s0, M = 1e-7, 0.3183098861837907, 0.5, 100.0
    net = tent(w, c, s0, M)
    try:
        cfg = _cfg(**kw)
    except (TypeError, ValueError) as e:  # option not available in this version
        pytest.skip(str(e))
    pc = _run(net, cfg)
    thr = F(s0) + F(w) / F(M)
    for r in pc.certified:
        lo, hi = float(r.box.lo[0]), float(r.box.hi[0])
        share = _unsafe_len(lo, hi, thr) / (F(hi) - F(lo)) if hi > lo else F(int(F(lo) <= thr))
        g = r.guarantee
        if g is not None and g.kind.name == "PROBABILISTIC":
            assert share <= F(cfg.rho), (r.box, share)
        else:
            assert share == 0, ("false proof", r.box, g)


# ---------------------------------------------------------------- 3. sampling: uniform, fresh, all n decided
from scipy.stats import kstest  # noqa: E402


class _Spy:
    """Replaces eprove._decide_chunk by the ground truth (s > thr is safe for all z) and records every group."""

    def __init__(self, thr: F, c: float):
        self.thr, self.c, self.groups, self.pre_groups = thr, c, [], []

    def __call__(self, net, s, k, n, Z_, unsafe, cfg, rng, deadline, tm, pre=None):
        assert s.shape == (k * n, 1)
        truth = np.array([F(float(v)) > self.thr for v in s[:, 0]])
        if pre is not None:
            assert not (pre & ~truth).any(), "a point proved by trial halves is unsafe"
        for i in range(k):
            self.groups.append((s[i * n:(i + 1) * n, 0].copy(), truth[i * n:(i + 1) * n].copy()))
        return truth.copy(), ~truth, np.full((k * n, 1), self.c)


@pytest.mark.parametrize("kw", [dict(prove_boxes=False), dict(), dict(refine="widest")],
                         ids=["sampling_loop", "refine_try", "refine_widest"])
def test_sampling_uniform_fresh_all_decided(monkeypatch, kw):
    w, c, s0, M = 1e-7, 0.3183098861837907, 0.5, 100.0
    thr = F(s0) + F(w) / F(M)
    net = tent(w, c, s0, M)
    n = 200
    cfg = _cfg(n_points=n, rho=0.05, delta=0.99, screen_points=n, max_depth=8, **kw)
    spy = _Spy(thr, c)
    monkeypatch.setattr(ep, "_decide_chunk", spy)
    pc = _run(net, cfg, seed=3)
    probs = [r for r in pc.certified if r.guarantee is not None and r.guarantee.kind.name == "PROBABILISTIC"]
    assert probs, "nothing certified probabilistically: test does not exercise acceptance"
    assert len(spy.groups) <= cfg.box_budget
    allpts = np.concatenate([g for g, _ in spy.groups])
    assert len(np.unique(allpts)) == len(allpts), "sample points repeated"
    u = []
    for r in probs:
        lo, hi = float(r.box.lo[0]), float(r.box.hi[0])
        mine = [(g, t) for g, t in spy.groups if len(g) == n and g.min() >= lo and g.max() <= hi
                and (g.max() - g.min()) > 0.8 * (hi - lo)]
        assert mine, f"no group of {n} decided points for accepted box {r.box}"
        g, t = mine[-1]
        assert t.all(), f"accepted box {r.box} had {int((~t).sum())} unsafe points"
        u.append((g - lo) / (hi - lo))
    u = np.concatenate(u)
    assert kstest(u, "uniform").pvalue > 1e-4


def test_sampling_seeded(monkeypatch):
    w, c, s0, M = 1e-7, 0.3183098861837907, 0.5, 100.0
    thr = F(s0) + F(w) / F(M)
    net = tent(w, c, s0, M)
    cfg = _cfg(n_points=200, rho=0.05, delta=0.99, screen_points=200, max_depth=6, prove_boxes=False)
    runs = []
    for seed in (0, 0, 1):
        spy = _Spy(thr, c)
        monkeypatch.setattr(ep, "_decide_chunk", spy)
        _run(net, cfg, seed=seed)
        runs.append(np.concatenate([g for g, _ in spy.groups]))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0][:200], runs[2][:200])


def test_one_unsafe_point_blocks_acceptance(monkeypatch):
    """A decider that leaves exactly one of n points unsafe (or open) must prevent a certified box."""
    net = tent(1e-7, 0.3, 5.0, 1.0)  # (truly all unsafe; the stub lies 'safe' except one point)
    for mode in ("bad", "open"):
        def stub(net_, s, k, n, Z_, unsafe, cfg, rng, deadline, tm, pre=None, mode=mode):
            safe = np.ones(k * n, dtype=bool)
            bad = np.zeros(k * n, dtype=bool)
            for i in range(k):
                safe[i * n + n // 2] = False
                if mode == "bad":
                    bad[i * n + n // 2] = True
            return safe, bad, np.zeros((k * n, 1))
        monkeypatch.setattr(ep, "_decide_chunk", stub)
        monkeypatch.setattr(ep, "_exact_points", lambda net_, prop, s_box, sf, bd, *a, **k: (sf, bd, None))
        for kw in (dict(prove_boxes=False), dict()):
            pc = _run(net, _cfg(n_points=100, rho=0.05, delta=0.9, screen_points=10, max_depth=4, **kw))
            assert not [r for r in pc.certified if r.guarantee and r.guarantee.kind.name == "PROBABILISTIC"], (mode, kw)


# ---------------------------------------------------------------- 3-D context, l1-ball sliver; float-rounding ties
def l1_sliver(w: float, c: np.ndarray) -> Network:
    """y1 - y0 = w - sum_j |z_j - c_j|  (inputs [s, z_1..z_3]); unsafe for every s (at z = c)."""
    d = len(c)
    W1 = np.zeros((2 * d, 1 + d))
    b1 = np.zeros(2 * d)
    for j in range(d):
        W1[2 * j, 1 + j], b1[2 * j] = 1.0, -c[j]
        W1[2 * j + 1, 1 + j], b1[2 * j + 1] = -1.0, c[j]
    W2 = np.vstack([np.zeros(2 * d), -np.ones(2 * d)])
    return Network.from_layers([(W1, b1), (W2, np.array([0.0, w]))], name="l1")


Z3 = Box(-np.ones(3), np.ones(3))


@pytest.mark.parametrize("w", [0.0, 1e-12, 1e-7])
@pytest.mark.parametrize("c", [[0.1234567, -0.4444444, 0.9999999], [1.0, 1.0, -1.0], [0.0, 0.0, 0.0]])
def test_l1_sliver_3d_never_safe(w, c):
    c = np.array(c)
    net = l1_sliver(w, c)
    s = np.linspace(-1, 1, 4)[:, None]
    assert not fz.prove_points(net, s, Z3, UNSAFE).any()
    sf, bd, zb = fz.split_z_prove(net, s, Z3, UNSAFE, rounds=10)
    assert not sf.any()
    for i in np.flatnonzero(bd):
        assert F(w) - sum(abs(F(float(zb[i, j])) - F(float(c[j]))) for j in range(3)) >= 0
    v = fz.decide_points(net, s, Z3, UNSAFE, rng=np.random.default_rng(0), exact=False, z_rounds=8)
    assert not v.safe.any()


def test_prove_points_float_ties_fuzz():
    """Random c, random Z containing c, w in {0, subnormal, tiny}: never proved safe (the tie at z = c is unsafe)."""
    rng = np.random.default_rng(0)
    for t in range(600):
        c = float(rng.uniform(-1, 1))
        w = [0.0, 5e-324, 1e-300, 1e-20, 1e-17][t % 5]
        lo, hi = c - 2 * rng.random(), c + 2 * rng.random()
        net = tent(w, c)
        s = np.array([[float(rng.uniform(-1, 1))]])
        zb = Box([lo], [hi])
        assert not fz.prove_points(net, s, zb, UNSAFE)[0], (w, c, lo, hi)
        assert not fz.split_z_prove(net, s, zb, UNSAFE, rounds=3)[0][0], (w, c, lo, hi)


MORE = [dict(exact_boxes="stalled"), dict(split_witness="smart"), dict(prove_boxes=False, split="distr"),
        dict(z_split_rounds=12, rescue_max=500), dict(screen_points=1)]


@pytest.mark.slow
@pytest.mark.parametrize("kw", MORE, ids=[str(k) for k in MORE])
def test_eprove_sliver_more_configs(kw):
    test_eprove_sliver_no_false_certificates(kw)


@pytest.mark.parametrize("kw", [dict(), dict(prove_boxes=False), dict(exact_points=0, z_split_rounds=2)],
                         ids=["default", "sampling", "no_exact"])
def test_eprove_all_unsafe_3d_sliver_certifies_nothing(kw):
    """Every s is unsafe (at z = c, a 3-D l1 ball of radius 1e-7): no box may be certified at all."""
    net = l1_sliver(1e-7, np.array([0.1234567, -0.4444444, 0.7777777]))
    prop = Property("l1", (Box([0.0], [1.0]),), Z3, UNSAFE)
    pc = ep.eprove_property(net, prop, _cfg(max_depth=5, **kw), seed=0)
    assert not pc.certified, [(r.box, r.guarantee) for r in pc.certified]
