"""``fearl eval``: the paper's Table 2 row of a shipped decomposed policy (needs the [train] extra)."""

__all__ = ["episodes", "report"]
