"""Hand-built Module S networks with known forall-z safe regions (shared by tests/certify)."""

import numpy as np

from fearl.box import Box
from fearl.nn.network import Network
from fearl.spec.property import Property, Spec, UnsafeSet


def halfplane_net(d_c: int = 3, threshold: float = 0.5) -> tuple[Network, Property]:
    """Action 0 wins iff s_x < threshold, whatever z (y0 - y1 = threshold - s_x); action 1 is forbidden on [0,1]^2."""
    n_in = 2 + d_c
    W1 = np.zeros((3, n_in))
    b1 = np.zeros(3)
    W1[0, 0] = 1.0  # relu(s_x)
    W1[1, 2] = 1.0  # relu(z1 + 1) = z1 + 1: a z-term that cancels in y0 - y1
    b1[1] = 1.0
    W1[2, 1] = 1.0  # relu(s_y)
    W3 = np.array([[-1.0, 0.3, 0.2], [0.0, 0.3, 0.2]])
    net = Network.from_layers([(W1, b1), (np.eye(3), np.zeros(3)), (W3, np.array([threshold, 0.0]))], name="halfplane")
    prop = Property("half", (Box([0, 0], [1, 1]),), Box(-np.ones(d_c), np.ones(d_c)),
                    UnsafeSet.from_forbidden_actions([1], 2))
    return net, prop


def sliver_net(eps: float = 1e-4, m2: float = 100.0) -> tuple[Network, Property]:
    """Unsafe iff z1 >= 1 - eps/2 (a thin z sliver) and s_x >= 0.5 - 1/m2 (roughly).

    For all z: the unsafe sensor set is {s_x >= 0.49} (about half the box);
    jointly in (s, z) the unsafe volume is only ~eps/8 of the box x Z.
    """
    m = 2.0 / eps
    W1 = np.zeros((2, 4))
    W1[0, 0] = -1.0  # relu(0.5 - s_x)
    W1[1, 2] = 1.0  # relu(z1 + 1)
    W2 = np.array([[-m2, m]])
    net = Network.from_layers(
        [(W1, np.array([0.5, 1.0])), (W2, np.array([-m * (2 - eps)])), (np.array([[0.0], [1.0]]), np.array([1.0, 0.0]))],
        name="sliver",
    )
    prop = Property("sliver", (Box([0, 0], [1, 1]),), Box(-np.ones(2), np.ones(2)), UnsafeSet.from_forbidden_actions([1], 2))
    return net, prop


def spec_of(net: Network, *props: Property, digest: str = "d" * 64) -> Spec:
    p = props[0]
    d_s = p.d_s
    return Spec(tuple(f"s{i}" for i in range(d_s)), Box(np.zeros(d_s), np.ones(d_s)), p.z_box,
                tuple(f"a{i}" for i in range(net.output_dim)), True, tuple(props), source="test.spec", digest=digest)


#: Small but valid probabilistic settings: 500 points cover 243 boxes at rho 2 %, delta 99 %.
# sample_from_depth 4 (the default before issue 12): these tests exercise the sampling stages
SMALL_EPROVE = {"n_points": 500, "rho": 0.02, "delta": 0.99, "max_depth": 10, "sample_from_depth": 4}


def rederive(d: dict) -> None:
    """Recompute the derived fields (shares, statuses, box counts) of a certificate dict in place,
    as a careful forger would after editing its boxes."""
    from fearl.certify.certificate import Certificate
    from fearl.result import combine

    for p in d["properties"]:
        for k in ("certified_share", "refuted_share", "undecided_share", "status", "n_boxes"):
            p.pop(k, None)
    d.pop("status", None)
    c = Certificate.from_json({**d, "status": "violated"})
    for p, q in zip(d["properties"], c.properties):
        p["certified_share"], p["refuted_share"], p["undecided_share"] = q.certified_share, q.refuted_share, q.undecided_share
        p["status"], p["n_boxes"] = q.status.value, q.n_boxes
    d["status"] = combine(q.status for q in c.properties).value


def write_model_and_spec(tmp_path, net: Network, spec_text: str, *, max_depth: int):
    """``net`` saved as ``m.onnx`` and ``spec_text`` as ``p.spec`` under ``tmp_path``, with the
    ``enumerate`` certificate of the pair (seed 0): ``(model path, spec path, certificate)``."""
    from fearl.certify.api import certify
    from fearl.nn.onnx_io import save_onnx

    model = tmp_path / "m.onnx"
    save_onnx(net, model)
    spec = tmp_path / "p.spec"
    spec.write_text(spec_text)
    return model, spec, certify(model, spec, "enumerate", config={"max_depth": max_depth}, seed=0)
