"""Empirical (sampled) spec checks of Module S, for training and model cards.

Nothing here is a proof.  :func:`sample_precondition` draws safety vectors
``s`` uniformly (by volume) from a property's precondition boxes;
:func:`joint_forbidden` gives, per sample, the union of the actions forbidden
by EVERY property whose precondition contains it (a state can lie in several
preconditions, e.g. Indoor rays close on the left and in front); rows where
that union is every action are *conflict* states in which no network can be
safe (the paper's Indoor table has them), and are excluded and counted.

:func:`forall_z_check` reports, per property,

* ``joint_violation_share``: share of ``(s, z)`` pairs, ``s`` uniform in the
  precondition (conflicts excluded), ``z`` uniform in the spec's ``Z``, whose
  output lies in the property's unsafe set (ties count as unsafe);
* on a subset of ``s``: the share with a violating ``z`` found by the
  verifiers' falsifier (:func:`fearl.certify.forall_z.falsify_points`,
  random corners + sign-gradient steps over ``z``), i.e. a lower bound of the
  share of ``s`` with SOME violating ``z``, and the share whose whole
  ``{s} x Z`` sound bounds prove safe (a per-point proof).

torch is not imported.
"""

from __future__ import annotations

import numpy as np

from fearl.nn.network import Network


def sample_precondition(prop, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, d_s)`` points uniform over the union of ``prop.sensor_boxes`` (overlaps weighted twice)."""
    boxes = prop.sensor_boxes
    vol = np.array([float(np.prod(np.where(b.hi > b.lo, b.hi - b.lo, 1.0))) for b in boxes])
    k = rng.choice(len(boxes), size=n, p=vol / vol.sum())
    lo = np.stack([b.lo for b in boxes])[k]
    hi = np.stack([b.hi for b in boxes])[k]
    return lo + rng.random((n, lo.shape[1])) * (hi - lo)


def _faces(spec, box) -> np.ndarray:
    """Per sensor: -1 if the box's lower bound is inside the domain, +1 the upper, 0 neither (free)."""
    dom = spec.sensor_domain
    return np.where(box.lo > dom.lo, -1.0, np.where(box.hi < dom.hi, 1.0, 0.0))


def sample_near_overlaps(spec, prop, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, d_s)`` points of ``prop``'s precondition whose free sensors sit around another property's.

    Each row picks a partner property ``j != prop`` uniformly; every sensor that ``prop``
    leaves free and ``j`` constrains is drawn uniformly in ``j``'s interval widened to twice
    its width away from ``j``'s inner face (clipped to the domain): half inside the overlap
    of the two preconditions, half just outside it.  These are the states where two
    properties pull towards different actions (e.g. Indoor: obstacles close on the left
    and nearly close on the right), which uniform sampling almost never visits.
    """
    others = [q for q in spec.properties if q is not prop and q.unsafe.forbidden_actions is not None]
    s = sample_precondition(prop, n, rng)
    if not others:
        return s
    free = _faces(spec, prop.sensor_boxes[0]) == 0
    dom = spec.sensor_domain
    pick = rng.integers(len(others), size=n)
    for k, q in enumerate(others):
        rows = pick == k
        b = q.sensor_boxes[0]
        f = _faces(spec, b)
        w = b.hi - b.lo
        lo = np.maximum(np.where(f < 0, b.lo - w, b.lo), dom.lo)
        hi = np.minimum(np.where(f > 0, b.hi + w, b.hi), dom.hi)
        cand = lo + rng.random((int(rows.sum()), len(lo))) * (hi - lo)
        cols = free & (f != 0)
        s[np.ix_(rows, cols)] = cand[:, cols]
    return s


def _inside(prop, s: np.ndarray) -> np.ndarray:
    r = np.zeros(len(s), dtype=bool)
    for b in prop.sensor_boxes:
        r |= np.all((s >= b.lo) & (s <= b.hi), axis=1)
    return r


def joint_forbidden(spec, s: np.ndarray) -> np.ndarray:
    """``(n, n_actions)`` bool: actions forbidden at ``s`` by any property of ``spec``."""
    forb = np.zeros((len(s), spec.n_outputs), dtype=bool)
    for p in spec.properties:
        fa = p.unsafe.forbidden_actions
        if fa is None:
            continue
        m = np.zeros(spec.n_outputs, dtype=bool)
        m[list(fa)] = True
        forb |= _inside(p, s)[:, None] & m[None, :]
    return forb


def conflict_mask(spec, s: np.ndarray) -> np.ndarray:
    """``(n,)`` True where the spec forbids every action at ``s`` (no safe choice exists)."""
    return joint_forbidden(spec, s).all(axis=1)


def forall_z_check(net: Network, spec, *, n: int = 100_000, n_points: int = 2_000, seed: int = 0,
                   prove: bool = True, strong: tuple[int, int] | None = (32, 32), near: bool = True) -> dict:
    """Sampled violation shares of every property, for ``z`` anywhere in the spec's ``Z``.

    Args:
        net: Module S with ``spec.n_inputs`` inputs.
        spec: the lowered spec.
        n: ``(s, z)`` samples per property for ``joint_violation_share``.
        n_points: ``s`` samples per property for the falsifier / per-point bounds (0 skips).
        seed: seeds every draw.
        prove: also run sound bounds on ``{s} x Z`` for the ``n_points`` samples.
        strong: ``(random z, gradient steps)`` of a second, stronger falsifier pass on
            the same points (the first uses the verifiers' defaults 8 and 8); None skips it.
        near: also falsify ``n_points`` points from :func:`sample_near_overlaps`.

    Returns:
        ``{"properties": {name: {...}}, "n": n, "n_points": n_points, "seed": seed}``; per property:
        ``joint_violation_share``, ``conflict_share`` (excluded samples), ``falsified_share`` (s with a
        violating z found by the default falsifier), ``falsified_share_strong`` (by the
        stronger pass), ``falsified_share_near_overlaps`` (both passes, on points next to other
        properties' preconditions), ``proved_share`` (s proved safe for all z; None if ``prove`` is off).
    """
    from fearl.certify.forall_z import falsify_points, prove_points

    rng = np.random.default_rng(seed)
    out = {}
    Z = spec.z_box
    for p in spec.properties:
        s = sample_precondition(p, n, rng)
        conf = conflict_mask(spec, s)
        s = s[~conf]
        z = Z.lo + rng.random((len(s), Z.dim)) * (Z.hi - Z.lo)
        y = net.forward(np.concatenate([s, z], axis=1))
        viol = np.asarray(p.unsafe.contains(y), dtype=bool)
        rec = {
            "joint_violation_share": float(viol.mean()) if len(s) else 0.0,
            "joint_samples": int(len(s)),
            "conflict_share": float(conf.mean()),
        }
        if n_points:
            sp = sample_precondition(p, n_points, rng)
            sp = sp[~conflict_mask(spec, sp)]
            found, _ = falsify_points(net, sp, Z, p.unsafe, rng=rng)
            rec["falsified_share"] = float(found.mean()) if len(sp) else 0.0
            if strong is not None:
                f2, _ = falsify_points(net, sp, Z, p.unsafe, rng=rng, n_random=strong[0], pgd_steps=strong[1])
                rec["falsified_share_strong"] = float((found | f2).mean()) if len(sp) else 0.0
            rec["points"] = int(len(sp))
            rec["proved_share"] = float(prove_points(net, sp, Z, p.unsafe).mean()) if (prove and len(sp)) else None
            if near:
                sn = sample_near_overlaps(spec, p, n_points, rng)
                sn = sn[~conflict_mask(spec, sn)]
                f1, _ = falsify_points(net, sn, Z, p.unsafe, rng=rng)
                if strong is not None:
                    f1 |= falsify_points(net, sn, Z, p.unsafe, rng=rng, n_random=strong[0], pgd_steps=strong[1])[0]
                rec["falsified_share_near_overlaps"] = float(f1.mean()) if len(sn) else 0.0
        out[p.name] = rec
    return {"properties": out, "n": n, "n_points": n_points, "seed": seed, "strong": list(strong) if strong else None, "z_box": [float(Z.lo.min()), float(Z.hi.max())]}


def pad_context(net: Network, d_in: int) -> Network:
    """``net`` with zero first-layer weights appended for inputs ``net.input_dim .. d_in - 1``.

    The padded network computes exactly the same function of the first
    ``net.input_dim`` inputs and ignores the rest, so a property "for all z in
    [-1,1]^d_c" of the padded network is the same property over the real
    context dimensions.
    """
    if d_in < net.input_dim:
        raise ValueError(f"cannot pad {net.input_dim} inputs down to {d_in}")
    W0 = np.asarray(net.weights[0])
    W0 = np.concatenate([W0, np.zeros((W0.shape[0], d_in - net.input_dim))], axis=1)
    return Network((W0, *net.weights[1:]), tuple(net.biases), name=net.name)


__all__ = ["sample_precondition", "sample_near_overlaps", "joint_forbidden", "conflict_mask", "forall_z_check", "pad_context"]
