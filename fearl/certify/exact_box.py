"""The exact decision of one certification box (or point) over ``box x Z``.

``enumerate``, ``eprove`` and the for-all-z point decisions call
:func:`decide_exactly`; the ``exact`` backend's MILP race is not used there
(see :func:`per_box_bab`).
"""

from __future__ import annotations

import time

from fearl.result import Status


def per_box_bab():
    """The exact backend's config for deciding one certification box: no MILP race.

    The race (:mod:`fearl.solvers.portfolio`) answers with whichever engine finishes
    first, so its witness depends on timing; certification splits boxes along
    witnesses, and the same seed must give the same certificate.  Certification runs
    the two engines one after the other instead (:func:`decide_exactly`).  For the
    same reason no ``falsify_share`` (its top-ups are sized by elapsed time), and no
    face samples: they find float64 ties of heads that are safe in real arithmetic
    (a head safe by ``2^-60`` lost 3 % of a proved property to float-tie witnesses,
    ``tests/shield/test_shield_trust_audit.py``).  No linear-region walk either
    (:mod:`fearl.solvers.regions`): its LP optima are the regions' vertices, where
    such ties sit, as the faces' points do.
    """
    from fearl.solvers.configs import BabConfig

    return BabConfig(portfolio=False, falsify_share=0.0, face_pin=0.0, region_lps=0)


def decide_exactly(net, query, *, deadline: float, seed: int):
    """Decide one certification box: branch and bound for half the time left, then the MILP.

    Sequential, so the answer (and its witness) does not depend on which engine a
    loaded machine happens to finish first; the MILP keeps the race's strength on
    boxes where it is the faster engine.

    Returns:
        The :class:`~fearl.result.Result` of the engine that decided, else BaB's.
    """
    from fearl.solvers import bab, milp

    now = time.perf_counter()
    res = bab.decide(net, query, deadline=now + 0.5 * max(0.0, deadline - now), seed=seed, config=per_box_bab())
    if res.status in (Status.HOLDS, Status.VIOLATED) or time.perf_counter() >= deadline:
        return res
    got = milp.decide(net, query, deadline=deadline, seed=seed)
    return got if got.status in (Status.HOLDS, Status.VIOLATED) else res


def decide_box(net, prop, box, *, box_timeout: float, deadline: float | None, seed: int):
    """:func:`decide_exactly` on ``box x Z`` of property ``prop`` within ``box_timeout`` seconds
    (and the run's ``deadline``, absolute ``time.perf_counter()``; ``None``: none).

    Returns:
        ``(result, seconds)``, or ``(None, 0.0)`` when the deadline has already passed.
    """
    from fearl.solvers.query import Query

    now = time.perf_counter()
    if deadline is not None and now >= deadline:
        return None, 0.0
    dl = now + box_timeout if deadline is None else min(deadline, now + box_timeout)
    res = decide_exactly(net, Query(box.concat(prop.z_box), prop.unsafe, name=prop.name, d_s=prop.d_s),
                         deadline=dl, seed=seed)
    return res, time.perf_counter() - now
