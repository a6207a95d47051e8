"""Synthetic specs and certificates for the shield tests (no solver needed)."""

from __future__ import annotations

import itertools

import numpy as np

from fearl.box import Box
from fearl.certify.certificate import BoxRecord, Certificate, PropertyCertificate
from fearl.result import EXACT, Counterexample, Guarantee, GuaranteeKind, combine
from fearl.spec.property import Property, Spec, UnsafeSet

PROB = Guarantee(GuaranteeKind.PROBABILISTIC, rho=0.005, delta=0.9999, n=3500, covers="sensor volume, all z")


def make_spec(props, *, d_s=2, n_actions=4, domain=(0.0, 1.0), d_c=3, digest="synthetic-digest"):
    """``props``: list of (name, [(lo, hi), ...] precondition boxes, forbidden actions)."""
    z = Box(-np.ones(d_c), np.ones(d_c))
    properties = tuple(
        Property(name, tuple(Box(lo, hi) for lo, hi in boxes), z, UnsafeSet.from_forbidden_actions(forb, n_actions))
        for name, boxes, forb in props
    )
    return Spec(
        sensor_names=tuple(f"s{i}" for i in range(d_s)),
        sensor_domain=Box(np.full(d_s, domain[0]), np.full(d_s, domain[1])),
        z_box=z,
        output_names=tuple(f"a{i}" for i in range(n_actions)),
        discrete_actions=True,
        properties=properties,
        digest=digest,
    )


def playground_spec(**kw):
    """The paper's Playground properties (Right 0, Left 1, Up 2, Down 3)."""
    return make_spec(
        [
            ("right_wall", [([0.9, 0.0], [1.0, 1.0])], [0]),
            ("left_wall", [([0.0, 0.0], [0.1, 1.0])], [1]),
            ("top_wall", [([0.0, 0.9], [1.0, 1.0])], [2]),
            ("bottom_wall", [([0.0, 0.0], [1.0, 0.1])], [3]),
        ],
        **kw,
    )


def split_box(box: Box, k: int) -> list[Box]:
    """``box`` cut into ``k`` equal parts per dimension (``k**d`` boxes)."""
    edges = [np.linspace(a, b, k + 1) for a, b in zip(box.lo, box.hi)]
    out = []
    for idx in itertools.product(range(k), repeat=box.dim):
        lo = [edges[d][i] for d, i in enumerate(idx)]
        hi = [edges[d][i + 1] for d, i in enumerate(idx)]
        out.append(Box(lo, hi))
    return out


def make_certificate(spec, *, k=4, certified_share=0.7, seed=0, backend="enumerate", guarantee=EXACT,
                     spec_digest=None):
    """Each precondition box cut into ``k**d`` parts; a random share of them certified, the rest
    undecided or refuted (with a fake-but-well-formed witness)."""
    rng = np.random.default_rng(seed)
    props = []
    for p in spec.properties:
        recs = []
        for pb in p.sensor_boxes:
            for b in split_box(pb, k):
                u = rng.random()
                if u < certified_share:
                    recs.append(BoxRecord(b, "certified", guarantee, None, 2))
                elif u < certified_share + (1 - certified_share) / 2:
                    x = np.concatenate([b.lo, p.z_box.lo])
                    w = Counterexample(x=x, outputs=np.zeros(spec.n_outputs), d_s=spec.d_s, action=0)
                    recs.append(BoxRecord(b, "refuted", None, w, 2))
                else:
                    recs.append(BoxRecord(b, "undecided", None, None, 2))
        vol = sum(float(np.prod(b.widths)) for b in p.sensor_boxes)
        props.append(PropertyCertificate.build(p.name, vol, recs, 0.1))
    props = tuple(props)
    return Certificate(
        model={"path": "synthetic.onnx", "digest": "0" * 64, "input_dim": spec.n_inputs, "output_dim": spec.n_outputs},
        spec={"path": "synthetic.spec", "digest": spec.digest if spec_digest is None else spec_digest,
              "d_s": spec.d_s, "d_c": spec.d_c},
        backend=backend,
        config={},
        seed=seed,
        versions={},
        timings={"total": 0.1 * len(props)},
        properties=props,
        status=combine(p.status for p in props),
        guarantee_statement="synthetic certificate for tests",
    )
