"""Issue 8: random mutations of genuine certificates are never ACCEPTED unless they are still true.

The network is the half-plane net: every ``z`` gives ``y0 - y1 = 0.5 - s_x``, so the truth of every
claim is known in closed form (a sensor point is unsafe iff ``s_x >= 0.5``; a box's unsafe share is
the part of it with ``s_x >= 0.5``).  The oracle below never calls FEARL's checking code: partitions
are judged by :mod:`box_oracle` (brute force over the grid of all faces).
"""

import copy
import functools
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from fearl.box import Box
from fearl.certify.api import certify
from fearl.certify.certificate import Certificate
from fearl.certify.eprove import COVERS_FORALL_Z, COVERS_JOINT
from fearl.errors import CertificateError
from fearl.certify.recheck import recheck

from box_oracle import partition_oracle
from certify_nets import SMALL_EPROVE, halfplane_net, rederive, spec_of

VERDICTS = ("certified", "refuted", "undecided")
PRE = Box([0, 0], [1, 1])  # the property's precondition
T = 0.5  # unsafe iff s_x >= T


@functools.lru_cache(maxsize=None)
def _base(backend: str):
    net, prop = halfplane_net()
    spec = spec_of(net, prop)
    if backend == "enumerate":
        cert = certify(net, spec, "enumerate", config={"max_depth": 5}, seed=0)
    else:
        cert = certify(net, spec, "eprove", config={**SMALL_EPROVE, "max_depth": 6}, seed=0)
    return net, spec, cert.dumps()


# --------------------------------------------------------------------------- the oracle
def _unsafe_share(b: Box) -> float:
    w = b.hi[0] - b.lo[0]
    if w <= 0:
        return 1.0 if b.lo[0] >= T else 0.0
    return max(0.0, b.hi[0] - max(b.lo[0], T)) / w


def still_true(c: Certificate, base: Certificate) -> bool | None:
    """True / False, or None where a probabilistic claim is too close to call statistically."""
    if c.model != base.model or c.spec != base.spec or c.backend != base.backend:
        return False
    p = c.properties[0]
    recs = p.records
    if not math.isclose(p.region_volume, 1.0, rel_tol=1e-9):
        return False
    if any(np.any(r.box.lo < PRE.lo) or np.any(r.box.hi > PRE.hi) for r in recs):
        return False
    covered, pairs = partition_oracle(PRE, [r.box for r in recs])
    if not covered or pairs:
        return False
    ambiguous = False
    for r in recs:
        if r.verdict == "refuted":
            w = r.witness
            if not (r.box.contains(w.s) and np.all(np.abs(w.z) <= 1) and w.s[0] >= T):
                return False
        if r.verdict != "certified":
            continue
        g = r.guarantee
        if g.kind.value in ("exact", "sound-incomplete"):
            if r.box.hi[0] >= T:
                return False
            continue
        # probabilistic: only in eprove certificates, with the stated config's numbers
        cfg = c.config
        if c.backend == "enumerate" or g.covers not in (COVERS_FORALL_Z, COVERS_JOINT) or g.covers != COVERS_FORALL_Z:
            return False
        if (g.rho, g.delta, g.n) != (cfg.get("rho"), cfg.get("delta"), cfg.get("n_points")):
            return False
        from fearl.certify import stats

        try:
            need = stats.samples_needed(cfg["rho"], cfg["delta"], cfg["max_boxes"])
        except (ValueError, TypeError, KeyError):
            return False
        if cfg["n_points"] < need:
            return False
        share = _unsafe_share(r.box)
        if share > g.rho:
            if share <= max(5 * g.rho, g.rho + 0.1):
                ambiguous = True  # too close for a statistical re-test to be required to see it
            else:
                return False
    return None if ambiguous else True


# --------------------------------------------------------------------------- mutations


def _guarantees(d):
    cfg = d["config"]
    prob = {"kind": "probabilistic", "rho": cfg.get("rho", 0.02), "delta": cfg.get("delta", 0.99),
            "n": cfg.get("n_points", 500), "covers": COVERS_FORALL_Z}
    return [{"kind": "exact"}, {"kind": "sound-incomplete"}, prob, {**prob, "rho": 0.5},
            {**prob, "covers": COVERS_JOINT}, {**prob, "n": 5}]


def _mutate(data, d):
    p = d["properties"][0]
    recs = [(v, i) for v in VERDICTS for i in range(len(p[v]))]
    witnesses = [r["witness"] for r in p["refuted"]]
    kind = data.draw(st.sampled_from(["relabel", "grow", "shrink", "move", "drop", "degenerate", "duplicate",
                                      "guarantee", "config", "region_volume"]))
    v, i = data.draw(st.sampled_from(recs))
    r = p[v][i]

    def set_verdict(rec, to):
        rec.pop("witness", None)
        rec.pop("guarantee", None)
        if to == "certified":
            rec["guarantee"] = copy.deepcopy(data.draw(st.sampled_from(_guarantees(d))))
        elif to == "refuted" and witnesses:
            rec["witness"] = copy.deepcopy(data.draw(st.sampled_from(witnesses)))
        return rec

    if kind == "relabel":
        to = data.draw(st.sampled_from(VERDICTS))
        p[to].append(set_verdict(p[v].pop(i), to))
    elif kind in ("grow", "shrink", "move"):
        j = data.draw(st.integers(0, 1))
        delta = data.draw(st.sampled_from([1e-12, 1e-6, 0.01, 0.1, 0.3]))
        side = data.draw(st.sampled_from(["lo", "hi"]))
        sign = {"grow": -1 if side == "lo" else 1, "shrink": 1 if side == "lo" else -1}.get(kind, 1)
        if kind == "move":
            sign = data.draw(st.sampled_from([-1, 1]))
            r["lo"][j] += sign * delta
            r["hi"][j] += sign * delta
        else:
            r[side][j] += sign * delta
    elif kind == "drop":
        p[v].pop(i)
    elif kind == "degenerate":
        j = data.draw(st.integers(0, 1))
        at = data.draw(st.sampled_from(["lo", "mid"]))
        x = r["lo"][j] if at == "lo" else 0.5 * (r["lo"][j] + r["hi"][j])
        r["lo"][j] = r["hi"][j] = x
        if data.draw(st.booleans()):  # or a point box
            r["lo"][1 - j] = r["hi"][1 - j]
    elif kind == "duplicate":
        to = data.draw(st.sampled_from(VERDICTS))
        p[to].append(set_verdict(copy.deepcopy(r), to))
    elif kind == "guarantee":
        if "guarantee" not in r:
            return
        field = data.draw(st.sampled_from(["kind", "rho", "delta", "n", "covers"]))
        g = r["guarantee"]
        g.pop("statement", None)
        if field == "kind":
            g["kind"] = data.draw(st.sampled_from(["exact", "sound-incomplete", "probabilistic"]))
            if g["kind"] == "probabilistic":
                g.update({k: v for k, v in _guarantees(d)[2].items() if k not in g})
        elif field == "covers":
            g["covers"] = data.draw(st.sampled_from([COVERS_FORALL_Z, COVERS_JOINT, "x"]))
        elif field == "n":
            g["n"] = data.draw(st.sampled_from([1, 100, 10_000]))
        else:
            g[field] = data.draw(st.sampled_from([0.001, 0.3, 0.9, 0.999999]))
    elif kind == "config":
        field = data.draw(st.sampled_from(["rho", "delta", "n_points", "max_boxes"]))
        val = data.draw(st.sampled_from([1, 10, 500, 10**6] if field in ("n_points", "max_boxes") else [0.001, 0.3, 0.999999]))
        d["config"][field] = val
    elif kind == "region_volume":
        p["region_volume"] = data.draw(st.sampled_from([0.5, 1.0 + 1e-6, 2.0]))


def _fuzz(backend, data):
    net, spec, text = _base(backend)
    base = Certificate.from_json(json.loads(text))
    d = json.loads(text)
    for _ in range(data.draw(st.integers(1, 2))):
        _mutate(data, d)
    if data.draw(st.integers(0, 9)) > 0:  # mostly keep the derived fields consistent (a careful forger)
        try:
            rederive(d)
        except CertificateError:
            return
    try:
        cert = Certificate.from_json(d)
    except CertificateError:
        return  # malformed: refused at load (exit 2), never accepted
    truth = still_true(cert, base)
    rep = recheck(cert, net, spec, timeout=60, spot_samples=16)
    assert rep.verdict in ("accepted", "rejected", "incomplete")
    if truth is None:
        return
    assert not (rep.accepted and not truth), f"a false certificate was ACCEPTED:\n{json.dumps(d)[:3000]}"


FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


@pytest.mark.parametrize("backend", ["enumerate", "eprove"])
def test_mutated_certificates_never_accepted_unless_true(backend):
    given(st.data())(FUZZ(lambda data: _fuzz(backend, data)))()


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["enumerate", "eprove"])
def test_mutated_certificates_never_accepted_unless_true_long(backend):
    long = settings(FUZZ, max_examples=400, derandomize=False)
    given(st.data())(long(lambda data: _fuzz(backend, data)))()


@pytest.mark.parametrize("backend", ["enumerate", "eprove"])
def test_genuine_certificates_are_true_and_accepted(backend):
    # the oracle agrees with the genuine certificates (so the fuzz is not vacuous)
    net, spec, text = _base(backend)
    base = Certificate.from_json(json.loads(text))
    assert still_true(base, base) is True
    d = json.loads(text)
    rederive(d)
    assert recheck(Certificate.from_json(d), net, spec, timeout=60).accepted
