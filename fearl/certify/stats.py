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
from fractions import Fraction


def _check(rho: float, delta: float) -> None:
    if not 0.0 < rho < 1.0:
        raise ValueError(f"rho must be in (0, 1), got {rho!r}")
    if not 0.0 < delta < 1.0:
        raise ValueError(f"delta must be in (0, 1), got {delta!r}")


def box_failure_probability(rho: float, n: int) -> float:
    """``(1 - rho)^n``: chance that a box with violating share > rho passes n samples."""
    _check(rho, 0.5)
    return math.exp(n * math.log1p(-rho))


def covered(rho: float, delta: float, n: int, max_boxes: int) -> bool:
    """Exactly: ``max_boxes * (1 - rho)^n <= 1 - delta`` for the given floats (no rounding).

    Decided in log space where the two sides are clearly apart, else in exact rationals: float
    rounding once put :func:`samples_needed` one sample short (by a relative 1e-16) on the unsafe side.
    """
    if max_boxes <= 0:
        return True
    a, b = math.log(max_boxes), n * math.log1p(-rho)
    lhs, rhs = a + b, math.log1p(-delta)
    tol = 1e-12 * (1.0 + abs(a) + abs(b) + abs(rhs))  # far above the few ulps these logs can be off
    if lhs < rhs - tol:
        return True
    if lhs > rhs + tol or n > EXACT_MAX_N:
        return False  # too close to call cheaply: "not covered" is the safe answer
    return Fraction(max_boxes) * (1 - Fraction(rho)) ** n <= 1 - Fraction(delta)


#: Up to this many samples a too-close-to-call :func:`covered` is settled in exact rationals (milliseconds);
#: above, it answers "not covered" (one sample more, or one box fewer: never an unearned guarantee).
EXACT_MAX_N = 100_000


def samples_needed(rho: float, delta: float, max_boxes: int = 1) -> int:
    """Smallest ``n`` with ``max_boxes * (1 - rho)^n <= 1 - delta`` (decided by :func:`covered`).

    Above :data:`EXACT_MAX_N` samples, a bound too close to call in floating point counts as not
    met, so the answer may be a few above the smallest (a relative 1e-11): never below it.

    >>> samples_needed(0.005, 0.9999)     # one box at 99.99 %
    1838
    """
    _check(rho, delta)
    if max_boxes < 1:
        raise ValueError("max_boxes must be >= 1")
    n = max(1, math.ceil((math.log(max_boxes) - math.log1p(-delta)) / -math.log1p(-rho)))
    # the float estimate can be off by a few either way: settle it with the exact test
    while not covered(rho, delta, n, max_boxes):
        n += 1
    while n > 1 and covered(rho, delta, n - 1, max_boxes):
        n -= 1
    return n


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
    if k > 2**50:  # the float estimate is off by more than 1 here: back off by a margin the log test decides
        margin = 1e-9 * (1.0 + abs(n * math.log1p(-rho)) + abs(math.log1p(-delta)))
        k = math.floor(math.exp(log_k - margin))
        while k > 0 and not covered(rho, delta, n, k):
            margin *= 10.0
            k = math.floor(math.exp(log_k - margin))
        return k
    # the float floor can be off by a few: settle it with the exact test
    while k > 0 and not covered(rho, delta, n, k):
        k -= 1
    while covered(rho, delta, n, k + 1):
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
