"""Run-time shield: filters a policy's actions with a certificate's safe regions.

Layer: above fearl.certify (reads certificates); never imported by the verifier.
Public modules (import them by name; nothing is imported eagerly)."""

__all__ = ["index", "shield", "wrapper"]
