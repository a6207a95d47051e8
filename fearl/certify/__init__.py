"""Certification for every z: safe sensor regions (eprove, enumerate), certificates and their re-check.

Layer: above fearl.solvers (uses its bounds and exact engines), below fearl.shield and the CLI.
Public modules (import them by name; nothing is imported eagerly)."""

__all__ = ["api", "certificate", "configs", "crosscheck", "enumerate", "eprove", "forall_z", "plot", "recheck", "stats"]
