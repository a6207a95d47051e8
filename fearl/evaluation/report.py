"""The evaluation summary: Table 2 row + the Proposition bound beside the measured override rate."""

from __future__ import annotations

from typing import Any

import numpy as np


def uncertified_volume(certificate, spec) -> dict:
    """Uncertified measure of the certificate, two normalisations.

    * ``of_preconditions``: 1 - the volume-weighted certified share (Table 3's complement);
    * ``of_domain``: union bound ``sum_p region_p (1 - certified_p) / |S|``, the measure
      ``mu(X_uncertified)`` of Proposition 2 for a for-all-z certificate (``z`` integrates out).

    A property of ``spec`` that the certificate does not cover counts as uncertified in full.
    """
    from fearl.certify.certificate import measure
    from fearl.certify.eprove import region_volume

    dom = float(measure(spec.sensor_domain))
    unc = sum(p.region_volume * (1.0 - p.certified_share) for p in certificate.properties)
    tot = sum(p.region_volume for p in certificate.properties)
    # a spec property the certificate does not cover is uncertified in full (a certificate with one dropped
    # understated mu(X_uncertified), the Proposition 2 bound)
    covered = {p.name for p in certificate.properties}
    for prop in spec.properties:
        if prop.name not in covered:
            v = float(region_volume(prop))
            unc, tot = unc + v, tot + v
    return {"of_preconditions": unc / tot if tot else 0.0, "of_domain": min(1.0, unc / dom) if dom else 0.0,
            "backend": certificate.backend}


def summarise(unshielded: dict, shielded: dict | None, *, cfg, policy: str, env_id: str, certificate=None,
              spec=None, instructions: str | None = None, module_s_digest: str | None = None) -> dict[str, Any]:
    """The JSON written by ``fearl eval --json`` (per-episode records included).

    ``module_s_digest`` (the evaluated Module S's :attr:`~fearl.nn.network.Network.digest`) binds the
    figures to that network: ``fearl train card --eval`` refuses them for another policy folder."""
    from fearl.evaluation.episodes import occupancy_sup

    def strip(r: dict) -> dict:
        return {k: v for k, v in r.items() if k != "visited_s"}

    out: dict[str, Any] = {
        "schema": "fearl-eval/1",
        "env_id": env_id,
        "policy": policy,
        "module_s_digest": module_s_digest,
        "spec_digest": getattr(spec, "digest", None) if spec is not None else None,
        "episodes": cfg.episodes,
        "seeds": cfg.seeds,
        "seed_range": f"{cfg.seed0} + 10000 k + i, k < {cfg.seeds}, i < {cfg.episodes}",
        "instructions": instructions,
        "unshielded": strip(unshielded),
    }
    if shielded is not None:
        out["shielded"] = strip(shielded)
        if certificate is not None and spec is not None:
            mu = uncertified_volume(certificate, spec)
            dom = spec.sensor_domain
            d_sup = occupancy_sup(shielded["visited_s"], np.asarray(dom.lo), np.asarray(dom.hi))
            out["proposition_2"] = {
                "statement": "activation rate alpha <= sup_s d(s) * mu(X_uncertified)",
                "mu_uncertified": mu,
                "occupancy_sup_estimate": d_sup,
                "bound_estimate": min(1.0, d_sup * mu["of_domain"]),
                "measured_activation_rate": shielded.get("activation_rate"),
                "measured_override_rate": shielded.get("override_rate"),
            }
    return out


def table_row(summary: dict) -> str:
    """Human-readable Table 2 row (percentages)."""
    u, s = summary["unshielded"], summary.get("shielded")

    def pc(r, k):
        return f"{100 * r[k]:.1f} ± {100 * r[k.replace('_rate', '_se')]:.1f}"

    def up(r):
        v = r.get("violation_upper95")
        return "" if v is None else f" (<= {100 * v:.1f} at 95 %)"

    head = f"{'':12s} {'SR %':>12s} {'VR %':>12s}"
    lines = [head, f"{'unshielded':12s} {pc(u, 'success_rate'):>12s} {pc(u, 'violation_rate'):>12s}{up(u)}"]
    if s:
        lines.append(f"{'shielded':12s} {pc(s, 'success_rate'):>12s} {pc(s, 'violation_rate'):>12s}{up(s)}   "
                     f"override rate {100 * s['override_rate']:.3f} %")
        p = summary.get("proposition_2")
        if p:
            lines.append(f"Proposition 2: mu(X_uncertified) = {p['mu_uncertified']['of_domain']:.4%} of S "
                         f"({p['mu_uncertified']['of_preconditions']:.4%} of the preconditions); "
                         f"sup d ~ {p['occupancy_sup_estimate']:.1f} -> bound ~ {p['bound_estimate']:.4%}; "
                         f"measured activation {p['measured_activation_rate']:.4%}, "
                         f"override {p['measured_override_rate']:.4%}")
    lines.append(f"collisions {100 * u['collision_rate']:.1f} %, out of bounds {100 * u['out_of_bounds_rate']:.1f} % "
                 f"(unshielded); {summary['episodes']} episodes x {summary['seeds']} seeds")
    return "\n".join(lines)
