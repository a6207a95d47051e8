"""Sample-size maths of the probabilistic (Wilks / union-bound) guarantee.

One tested box: draw ``n`` independent uniform points; if all are safe, then
``P(violating share > rho and all n safe) <= (1 - rho)^n``.

A run tests many boxes, chosen adaptively, each with fresh points.  By the
union bound over *tested* boxes, if at most ``max_boxes`` boxes are ever
sampled, then with probability at least ``1 - max_boxes * (1 - rho)^n`` (over
the verifier's randomness) *every* accepted box has a violating share of at
most ``rho``.  Hence the per-run confidence ``delta`` needs

    n >= ln(max_boxes / (1 - delta)) / -ln(1 - rho).

Counting only the accepted boxes (the reference's ``(1 - (1-rho)^n)^k``) is not
justified when boxes are chosen adaptively; we count tested boxes, which bounds
the accepted ones, so our statement is the more conservative of the two.
"""

from __future__ import annotations

import math


def _check(rho: float, delta: float) -> None:
    if not 0.0 < rho < 1.0:
        raise ValueError(f"rho must be in (0, 1), got {rho!r}")
    if not 0.0 < delta < 1.0:
        raise ValueError(f"delta must be in (0, 1), got {delta!r}")


def box_failure_probability(rho: float, n: int) -> float:
    """``(1 - rho)^n``: chance that a box with violating share > rho passes n samples."""
    _check(rho, 0.5)
    return math.exp(n * math.log1p(-rho))


def samples_needed(rho: float, delta: float, max_boxes: int = 1) -> int:
    """Smallest ``n`` with ``max_boxes * (1 - rho)^n <= 1 - delta``.

    >>> samples_needed(0.005, 0.9999)     # one box at 99.99 %
    1838
    """
    _check(rho, delta)
    if max_boxes < 1:
        raise ValueError("max_boxes must be >= 1")
    n = math.ceil(math.log(max_boxes / (1.0 - delta)) / -math.log1p(-rho))
    # guard against the ceil landing one short through rounding
    for _ in range(4):  # the float ceil can be off by one either way
        if max_boxes * box_failure_probability(rho, n) > 1.0 - delta:
            n += 1
        elif n > 1 and max_boxes * box_failure_probability(rho, n - 1) <= 1.0 - delta:
            n -= 1
    return max(n, 1)


def max_boxes_covered(rho: float, delta: float, n: int) -> int:
    """Largest box budget ``k`` with ``k * (1 - rho)^n <= 1 - delta`` (0 if none).

    >>> max_boxes_covered(0.005, 0.9999, 3500)
    4161
    """
    _check(rho, delta)
    if n < 1:
        raise ValueError("n must be >= 1")
    log_k = math.log1p(-delta) - n * math.log1p(-rho)  # ln((1 - delta) / (1 - rho)^n)
    if log_k > 700:  # astronomically many: cap (no run samples that many boxes)
        return 10**300
    k = math.floor(math.exp(log_k))
    for _ in range(4):  # the float floor can be off by one
        if k > 0 and k * box_failure_probability(rho, n) > 1.0 - delta:
            k -= 1
        elif (k + 1) * box_failure_probability(rho, n) <= 1.0 - delta:
            k += 1
    return k


def run_confidence(rho: float, n: int, max_boxes: int) -> float:
    """``1 - max_boxes * (1 - rho)^n`` clipped at 0: the union-bound confidence."""
    return max(0.0, 1.0 - max_boxes * box_failure_probability(rho, n))


def reference_confidence(rho: float, n: int, k: int) -> float:
    """The reference eProVe's reported ``(1 - (1 - rho)^n)^k`` for ``k`` accepted boxes."""
    return (1.0 - box_failure_probability(rho, n)) ** k


# --------------------------------------------------------------------------- re-testing a certificate
def binomial_tail(v: int, m: int, p: float) -> float:
    """``P(Bin(m, p) >= v)``: the one-sided p-value of ``v`` violations in ``m`` points when the share is ``p``.

    >>> binomial_tail(0, 10, 0.5)
    1.0
    >>> round(binomial_tail(10, 10, 0.5), 6)
    0.000977
    """
    if v <= 0:
        return 1.0
    if v > m:
        return 0.0
    from scipy.stats import binom

    return float(min(1.0, max(0.0, binom.sf(v - 1, m, p))))


def binomial_upper(v: int, m: int, confidence: float) -> float:
    """One-sided Clopper-Pearson upper bound on a share from ``v`` hits in ``m`` draws.

    With probability at least ``confidence`` the true share is at most this.

    >>> round(binomial_upper(0, 3500, 0.9999), 6)
    0.002628
    """
    if m <= 0:
        return 1.0
    v = min(max(int(v), 0), m)
    if v >= m:
        return 1.0
    from scipy.stats import beta

    return float(beta.ppf(confidence, v + 1, m - v))
