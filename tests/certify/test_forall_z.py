import numpy as np

from fearl.box import Box
from fearl.certify.forall_z import decide_points, falsify_points, unsafe_margin
from fearl.nn.network import Network
from fearl.spec.property import UnsafeSet

from certify_nets import sliver_net


def test_sliver_points_decided_for_all_z(sliver):
    net, prop = sliver
    rng = np.random.default_rng(0)
    s = np.array([[0.2, 0.5], [0.45, 0.1], [0.6, 0.9], [0.95, 0.0]])
    v = decide_points(net, s, prop.z_box, prop.unsafe, rng=rng)
    # unsafe for all z iff s_x >= 0.49 (the violating z is in the thin sliver z1 ~ 1)
    assert v.safe.tolist() == [True, True, False, False]
    assert v.unsafe.tolist() == [False, False, True, True]
    x = np.concatenate([s[v.unsafe], v.z[v.unsafe]], axis=1)
    assert np.all(unsafe_margin(net, x, prop.unsafe) <= 0)  # the z found really violates
    assert np.all(prop.z_box.contains(v.z[v.unsafe]))


def test_falsifier_vs_brute_force_on_random_nets():
    # on tiny random nets, every point the falsifier calls unsafe is unsafe, and a dense z-grid
    # finds no violation for points the bounds stage calls safe
    for seed in range(5):
        net = Network.random([3, 8, 8, 3], seed=seed)
        unsafe = UnsafeSet.from_forbidden_actions([0], 3)
        zb = Box([-1, -1], [1, 1])
        rng = np.random.default_rng(seed)
        s = rng.random((40, 1))
        v = decide_points(net, s, zb, unsafe, rng=rng, exact=False)
        g = np.linspace(-1, 1, 41)
        zz = np.array(np.meshgrid(g, g)).reshape(2, -1).T
        for i in range(len(s)):
            x = np.concatenate([np.repeat(s[i : i + 1], len(zz), 0), zz], axis=1)
            grid_unsafe = bool(np.any(unsafe_margin(net, x, unsafe) <= 0))
            if v.safe[i]:
                assert not grid_unsafe
            if v.unsafe[i]:
                xi = np.concatenate([s[i], v.z[i]])[None]
                assert unsafe_margin(net, xi, unsafe)[0] <= 0


def test_falsify_points_deterministic():
    net, prop = sliver_net()
    s = np.random.default_rng(1).random((50, 2))
    a = falsify_points(net, s, prop.z_box, prop.unsafe, rng=np.random.default_rng(3))
    b = falsify_points(net, s, prop.z_box, prop.unsafe, rng=np.random.default_rng(3))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
