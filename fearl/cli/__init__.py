"""The ``fearl`` and ``fearl-spec`` command lines: thin layers over the library (top layer).

Public modules (import them by name; nothing is imported eagerly)."""

__all__ = ["main", "common", "certificate_cmd", "envs_cmd", "plot_cmd", "regress_cmd", "spec_cmd", "train_cmd", "verify_cmd"]
