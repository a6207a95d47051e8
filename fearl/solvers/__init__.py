"""Decision procedures for one query (a box and an unsafe output set): bounds, BaB, MILP, SMT, falsification.

Layer: above fearl.spec / fearl.nn, below fearl.certify and fearl.api.
Public modules (import them by name; nothing is imported eagerly)."""

__all__ = ["bab", "bounds", "configs", "falsify", "milp", "query", "registry", "replay", "smt"]
