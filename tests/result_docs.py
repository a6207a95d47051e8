"""Helpers for comparing result documents across runs (shared by the parallel tests)."""

TIMING_KEYS = ("seconds", "timings", "t_bounds", "t_falsify", "t_milp", "t_region", "t_lp", "t_z3", "versions")


def strip_timing(doc):
    """A result document without its wall-clock fields."""
    if isinstance(doc, dict):
        return {k: strip_timing(v) for k, v in doc.items() if k not in TIMING_KEYS}
    if isinstance(doc, list):
        return [strip_timing(v) for v in doc]
    return doc
