"""Independent re-checking of a certificate against a model and a spec.

``recheck(cert, net, spec)`` trusts nothing in the certificate but its boxes:

1. identity: the model's and spec's sha256 digests must equal the recorded
   ones -- otherwise :class:`~fearl.errors.CertificateError` (CLI exit 2): the
   certificate is about something else;
2. structure: every box lies in the property's precondition, boxes do not
   overlap, and their volumes add up to the precondition's (a partition);
3. refuted boxes: the witness is replayed in float64 and must lie in the box;
4. proved boxes (EXACT / SOUND): re-decided over ``box x Z`` with ANOTHER
   exact engine than the one that produced them (MILP; z3 for tiny nets),
   within the time budget; how many were re-checked is reported;
5. probabilistic boxes: re-sampled with a fresh seed and every point decided
   for all z (joint (s, z) points for ``eprove-joint-z`` certificates); a
   violating point rejects the certificate (the box would not have been
   accepted).

Accepted means no problem was found in what could be checked in time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fearl.box import Box
from fearl.certify.certificate import Certificate, measure
from fearl.certify.eprove import _name_key
from fearl.certify.forall_z import decide_points, joint_points_safe
from fearl.errors import CertificateError
from fearl.nn.network import Network
from fearl.result import GuaranteeKind, Status
from fearl.solvers.query import Query
from fearl.solvers.replay import replay

#: Networks with at most this many hidden neurons are re-checked with z3 (else MILP).
Z3_MAX_NEURONS = 16


@dataclass(frozen=True)
class RecheckReport:
    """Outcome of :func:`recheck`.

    Attributes:
        accepted: no problem found.
        reasons: why it was rejected (empty when accepted).
        counts: per-kind counters (boxes re-decided, not reached in time, ...).
        seconds: wall-clock time.
        seed: the fresh seed used for re-sampling.
        engine: the exact engine used for proved boxes.
    """

    accepted: bool
    reasons: tuple[str, ...]
    counts: dict = field(default_factory=dict)
    seconds: float = 0.0
    seed: int = 0
    engine: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "accepted": self.accepted,
            "reasons": list(self.reasons),
            "counts": dict(self.counts),
            "seconds": round(self.seconds, 6),
            "seed": self.seed,
            "engine": self.engine,
        }


def check_identity(cert: Certificate, net: Network, spec) -> None:
    """Raise CertificateError (listing every mismatch) if ``cert`` is not about ``net`` and ``spec``."""
    problems = []
    md, sd = cert.model.get("digest"), cert.spec.get("digest")
    if md != net.digest:
        problems.append(
            f"model digest mismatch: the certificate is for model sha256 {md}, the given model has {net.digest} "
            "(the model changed: certify it again)"
        )
    if sd != spec.digest:
        problems.append(
            f"spec digest mismatch: the certificate is for spec sha256 {sd}, the given spec has {spec.digest} "
            "(the spec changed: certify it again)"
        )
    if cert.spec.get("d_s") != spec.d_s or cert.spec.get("d_c") != spec.d_c:
        problems.append(f"spec dimensions differ: certificate d_s={cert.spec.get('d_s')}, d_c={cert.spec.get('d_c')}; "
                        f"spec d_s={spec.d_s}, d_c={spec.d_c}")
    if problems:
        raise CertificateError("\n".join(problems))


def recheck(
    cert: Certificate,
    net: Network,
    spec,
    *,
    seed: int | None = None,
    timeout: float | None = 60.0,
    samples: int | None = None,
    box_timeout: float = 2.0,
    engine: str | None = None,
) -> RecheckReport:
    """Re-check ``cert`` independently (see the module docstring).

    Args:
        cert: the certificate.
        net, spec: the model and spec it claims to be about.
        seed: fresh seed for re-sampling (default: ``cert.seed + 1``, so it differs).
        timeout: seconds for the whole re-check (``None``: unlimited).
        samples: points per probabilistic box (default: the certificate's ``n``).
        box_timeout: seconds of the exact engine per proved box.
        engine: ``"milp"`` or ``"z3"`` (default: z3 for tiny nets, else milp).

    Raises:
        CertificateError: model or spec digest mismatch.
    """
    t0 = time.perf_counter()
    deadline = None if timeout is None else t0 + timeout
    check_identity(cert, net, spec)
    seed = cert.seed + 1 if seed is None else int(seed)
    n_hidden = sum(net.hidden_sizes)
    engine = engine or ("z3" if n_hidden <= Z3_MAX_NEURONS else "milp")
    decide = _engine(engine)
    reasons: list[str] = []
    counts = {k: 0 for k in (
        "proved_boxes", "proved_rechecked", "proved_not_reached", "probabilistic_boxes", "probabilistic_resampled",
        "probabilistic_not_reached", "points_resampled", "refuted_boxes", "witnesses_replayed", "undecided_boxes")}
    names = [p.name for p in spec.properties]
    cnames = [p.name for p in cert.properties]
    if sorted(names) != sorted(cnames):
        reasons.append(f"properties differ: certificate has {cnames}, spec has {names}")
    joint = cert.backend == "eprove-joint-z"
    for pc in cert.properties:
        if pc.name not in names:
            continue
        prop = spec.property(pc.name)
        rng = np.random.default_rng([seed, _name_key(prop.name), 3])
        Z = prop.z_box
        recs = pc.records
        reasons += [f"{pc.name}: {m}" for m in _structure(prop, pc, recs)]
        # refuted: replay every witness
        for j, r in enumerate(pc.refuted):
            counts["refuted_boxes"] += 1
            w = r.witness
            if w is None or w.x.shape != (prop.d_s + prop.d_c,):
                reasons.append(f"{pc.name}: refuted box {j} has no usable witness")
                continue
            if not r.box.contains(w.x[: prop.d_s]):
                reasons.append(f"{pc.name}: refuted box {j}: its witness's s lies outside the box")
                continue
            cex, why = replay(net, Query(r.box.concat(Z), prop.unsafe, d_s=prop.d_s), w.x)
            if cex is None:
                reasons.append(f"{pc.name}: refuted box {j}: witness does not replay ({why})")
            else:
                counts["witnesses_replayed"] += 1
        counts["undecided_boxes"] += len(pc.undecided)
        # probabilistic: fresh samples
        prob = [r for r in pc.certified if r.guarantee is not None and r.guarantee.kind is GuaranteeKind.PROBABILISTIC]
        counts["probabilistic_boxes"] += len(prob)
        for j, r in enumerate(prob):
            if deadline is not None and time.perf_counter() >= deadline:
                counts["probabilistic_not_reached"] += len(prob) - j
                break
            m = samples or int(r.guarantee.n or 1)
            s = r.box.lo + rng.random((m, prop.d_s)) * r.box.widths
            if joint:
                z = Z.lo + rng.random((m, prop.d_c)) * Z.widths
                bad = ~joint_points_safe(net, np.concatenate([s, z], axis=1), prop.unsafe)
                zb = z
            else:
                v = decide_points(net, s, Z, prop.unsafe, rng=rng, exact=False, seed=seed)
                bad, zb = v.unsafe, v.z
            counts["points_resampled"] += m
            counts["probabilistic_resampled"] += 1
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                reasons.append(
                    f"{pc.name}: probabilistic box {r.box!r}: re-sampling found a violation at s={s[i].tolist()}, "
                    f"z={zb[i].tolist()} (the box would not have been accepted)"
                )
        # proved: re-decide with the other engine
        proved = [r for r in pc.certified if r.is_proof]
        counts["proved_boxes"] += len(proved)
        for j, r in enumerate(proved):
            now = time.perf_counter()
            if deadline is not None and now >= deadline:
                counts["proved_not_reached"] += len(proved) - j
                break
            dl = now + box_timeout if deadline is None else min(deadline, now + box_timeout)
            res = decide(net, Query(r.box.concat(Z), prop.unsafe, d_s=prop.d_s), deadline=dl, seed=seed)
            if res.status is Status.HOLDS:
                counts["proved_rechecked"] += 1
            elif res.status is Status.VIOLATED:
                ce = res.counterexample
                reasons.append(
                    f"{pc.name}: box {r.box!r} is certified ({r.guarantee.kind.value}) but {engine} finds a violation "
                    f"at x={ce.x.tolist() if ce is not None else '?'}"
                )
            else:
                counts["proved_not_reached"] += 1
    return RecheckReport(not reasons, tuple(reasons), counts, time.perf_counter() - t0, seed, engine)


def _engine(name: str):
    if name == "z3":
        from fearl.solvers import smt

        return smt.decide
    if name == "milp":
        from fearl.solvers import milp

        return milp.decide
    if name == "exact":
        from fearl.solvers import bab

        return bab.decide
    raise CertificateError(f"unknown re-check engine {name!r} (known: milp, z3, exact)")


def _structure(prop, pc, recs) -> list[str]:
    """The boxes must partition the precondition: inside it, no overlaps, volumes add up."""
    out: list[str] = []
    pre = [b for b in prop.sensor_boxes if not b.is_empty]
    want = math.fsum(measure(b) for b in pre)
    if not math.isclose(pc.region_volume, want, rel_tol=1e-9, abs_tol=1e-15):
        out.append(f"region_volume {pc.region_volume!r} differs from the precondition's {want!r}")
    if not recs:
        out.append("no boxes")
        return out
    L = np.stack([r.box.lo for r in recs])
    H = np.stack([r.box.hi for r in recs])
    if L.shape[1] != prop.d_s:
        return out + [f"boxes have dim {L.shape[1]}, the spec's sensors {prop.d_s}"]
    inside = np.zeros(len(recs), dtype=bool)
    for b in pre:
        inside |= np.all((L >= b.lo) & (H <= b.hi), axis=1)
    for i in np.flatnonzero(~inside)[:5]:
        out.append(f"box {Box(L[i], H[i])!r} ({recs[i].verdict}) is not inside the precondition")
    got = math.fsum(r.volume for r in recs)
    if not math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-15):
        out.append(f"box volumes add up to {got!r}, the precondition's is {want!r} (boxes missing or added)")
    for i, j in _overlaps(L, H)[:5]:
        out.append(f"boxes {Box(L[i], H[i])!r} ({recs[i].verdict}) and {Box(L[j], H[j])!r} ({recs[j].verdict}) overlap")
    return out


def _overlaps(L: np.ndarray, H: np.ndarray, limit: int = 5) -> list[tuple[int, int]]:
    """Pairs of boxes whose interiors intersect (degenerate sides: equal coordinates), sweep on dim 0."""
    n = L.shape[0]
    order = np.argsort(L[:, 0], kind="stable")
    Ls, Hs = L[order], H[order]
    flat = Hs - Ls == 0
    out: list[tuple[int, int]] = []
    for a in range(n):
        # candidates b > a in sorted order with L_b0 < H_a0 (or equal for degenerate dim 0)
        stop = np.searchsorted(Ls[:, 0], Hs[a, 0], side="right")
        if stop <= a + 1:
            continue
        lo = np.maximum(Ls[a], Ls[a + 1 : stop])
        hi = np.minimum(Hs[a], Hs[a + 1 : stop])
        ov = (lo < hi) | ((lo == hi) & flat[a] & flat[a + 1 : stop])
        hit = np.flatnonzero(np.all(ov, axis=1))
        for h in hit:
            out.append((int(order[a]), int(order[a + 1 + h])))
            if len(out) >= limit:
                return out
    return out
