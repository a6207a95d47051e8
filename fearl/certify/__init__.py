"""Certification for every z: safe sensor regions (eprove, enumerate), certificates and their re-check.

Layer: above fearl.solvers (uses its bounds and exact engines), below fearl.shield and the CLI.
Public modules (import them by name; nothing is imported eagerly), and the entry point
:func:`certify` (``fearl.certify.certify(model, spec, backend="eprove")`` -> a Certificate)."""

__all__ = ["certify", "api", "certificate", "configs", "crosscheck", "enumerate", "eprove", "forall_z", "plot", "recheck", "stats"]


def certify(model, spec, backend: str = "eprove", **kwargs):
    """Certify the for-all-z safe region of every property: a Certificate (see :func:`fearl.certify.api.certify`)."""
    from fearl.certify.api import certify as _certify

    return _certify(model, spec, backend=backend, **kwargs)
