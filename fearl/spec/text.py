"""Number and box text shared by diagnostics, the printer and the exporter."""

from __future__ import annotations

__all__ = ["box_text", "fmt_num", "interval_text"]


def fmt_num(x: float) -> str:
    """Shortest text that reads back as ``x`` (``1`` for ``1.0``)."""
    if x != x:
        return "nan"
    r = repr(float(x))
    if r.endswith(".0"):
        r = r[:-2]
    if r == "-0":
        r = "0"
    return r


def interval_text(lo: float, hi: float) -> str:
    """``[lo, hi]`` with both ends as :func:`fmt_num` writes them."""
    return f"[{fmt_num(lo)}, {fmt_num(hi)}]"


def box_text(names, lo, hi, dom_lo=None, dom_hi=None) -> str:
    """Compact text of a box: only coordinates narrower than the domain; runs of
    a vector (``lidar_1..lidar_3``) with equal bounds are merged."""
    parts: list[tuple[str, str, float, float]] = []  # (first name, last name, lo, hi)
    for i, nm in enumerate(names):
        if dom_lo is not None and lo[i] == dom_lo[i] and hi[i] == dom_hi[i]:
            continue
        if parts:
            first, last, plo, phi = parts[-1]
            base, _, idx = last.rpartition("_")
            if (plo, phi) == (lo[i], hi[i]) and idx.isdigit() and nm == f"{base}_{int(idx) + 1}" \
                    and i > 0 and names[i - 1] == last:
                parts[-1] = (first, nm, plo, phi)
                continue
        parts.append((nm, nm, lo[i], hi[i]))
    if not parts:
        return "whole domain"
    return ", ".join((f if f == l else f"{f}..{l}") + f" in {interval_text(a, b)}" for f, l, a, b in parts)
