"""A shipped decomposed policy: ``module_c/`` (torch) + ``module_s.onnx`` (what ``fearl verify`` proves).

Scores are computed with the ONNX Module S as read by :func:`fearl.nn.onnx_io.load_onnx`
(float64): the weights evaluated are the weights certified.  The certificate is in real
arithmetic, the scores are float64; where two scores are within rounding of each other the
float argmax may differ from the real one, which the shield accounts for (``Shield(model=net)``
in trust mode checks such steps) and ``fearl verify --semantics float64`` decides per box.
"""

from __future__ import annotations

from pathlib import Path
from typing import Hashable, Sequence

import numpy as np

from fearl.errors import ConfigError


class DeployedPolicy:
    """``scores(observations) -> (B, n_actions)`` of a policy folder.

    Args:
        folder: contains ``module_c/`` and ``module_s.onnx``.
    """

    def __init__(self, folder: str | Path):
        from fearl.nn.onnx_io import load_onnx
        from fearl.policy.registry import load_module_c

        folder = Path(folder)
        if not (folder / "module_s.onnx").is_file() or not (folder / "module_c").is_dir():
            raise ConfigError(f"{folder}: a policy folder needs module_c/ and module_s.onnx")
        self.folder = folder
        self.module_c = load_module_c(folder / "module_c")  # ModuleC, structured or VLA
        self.module_s = load_onnx(folder / "module_s.onnx")
        d_s = self.module_s.input_dim - self.module_c.d_c
        if d_s <= 0:
            raise ConfigError(f"{folder}: Module S has {self.module_s.input_dim} inputs, Module C gives "
                              f"d_c = {self.module_c.d_c}")
        self.d_s = d_s
        from fearl.policy.memory import EpisodeMemory, has_memory

        self.memory = EpisodeMemory(self.module_c) if has_memory(self.module_c) else None

    def context(self, observations: list[dict], keys: Sequence[Hashable] | None = None) -> np.ndarray:
        """``z`` per observation (``(B, d_c)``).

        Args:
            observations: raw env observations.
            keys: one per observation, naming its episode, for a Module C with memory
                (``ModuleCConfig.memory < 1``, :mod:`fearl.policy.memory`): a new key starts an
                episode, and every call must carry every running episode.  ``None``: each
                observation is the first of its episode (no memory).
        """
        if keys is not None and self.memory is not None:
            z = self.memory.context(observations, keys)
        else:
            from fearl.policy.acting import context

            z = context(self.module_c, observations)
        return checked_context(z, z_bound(self.module_c))

    def scores(self, observations: list[dict], keys: Sequence[Hashable] | None = None) -> np.ndarray:
        """Module S scores ``(B, n_actions)`` on ``x = [s; z]`` (``keys``: see :meth:`context`)."""
        z = self.context(observations, keys)
        s = np.stack([np.asarray(o["safety"], dtype=np.float64) for o in observations])
        sc = self.module_s.forward(np.concatenate([s, z], axis=1))
        if keys is not None and self.memory is not None:
            self.memory.propose(keys, sc)  # what the next step's Module C remembers (``last_proposal``)
        return sc


def z_bound(module_c) -> float:
    """The bound ``b`` with every ``z`` of ``module_c`` in ``[-b, b]^d_c`` (1 for a Module C that declares
    none: the decomposition's contract, ``z = tanh(.)``)."""
    return float(getattr(module_c, "z_bound", 1.0))


def checked_context(z, bound: float) -> np.ndarray:
    """``z`` as float64, or :class:`~fearl.errors.ConfigError` when an entry leaves ``[-bound, bound]``
    (or is NaN): a certificate quantifies over the context box that range is checked against
    (:func:`check_deployment`), so a ``z`` outside it would be scored by Module S where nothing was proved."""
    z = np.asarray(z, dtype=np.float64)
    if not np.all(np.abs(z) <= bound):
        bad = z[~(np.abs(z) <= bound)]
        raise ConfigError(f"Module C emitted z outside its declared range [-{bound:g}, {bound:g}] "
                          f"(e.g. {float(bad.flat[0])!r}): the certificate does not cover it")
    return z


def check_deployment(policy, spec) -> None:
    """Raise :class:`~fearl.errors.ConfigError` unless ``policy`` feeds ``spec``'s ``x = [s; z]``.

    Module S must read ``d_s + d_c`` inputs and score ``n_actions`` outputs, with ``d_s`` the
    spec's sensors and ``d_c`` Module C's context: a shield built from a certificate of that spec
    reads the first ``d_s`` entries as the certified sensors, so another split (same total) would
    bind the certificate's boxes to the wrong coordinates.  The certificate's own binding to the
    network is :class:`~fearl.shield.shield.Shield`'s ``model=`` check.

    Every ``z`` Module C can emit (``[-b, b]^d_c``, :func:`z_bound`) must lie in the spec's context
    box and in every property's: a property proved "for all z" in a smaller box says nothing about
    the steps whose ``z`` lies outside it, and the shield, which sees ``s`` only, would still treat
    them as certified.
    """
    net = policy.module_s
    d_c = getattr(getattr(policy, "module_c", None), "d_c", None)
    problems = []
    if getattr(policy, "d_s", None) != spec.d_s:
        problems.append(f"the policy reads d_s = {getattr(policy, 'd_s', None)} sensors, the spec declares {spec.d_s}")
    if d_c != spec.d_c:
        problems.append(f"Module C gives d_c = {d_c}, the spec's context has {spec.d_c} entries")
    if net.input_dim != spec.d_s + spec.d_c or net.output_dim != spec.n_outputs:
        problems.append(f"Module S has {net.input_dim} inputs and {net.output_dim} outputs, the spec needs "
                        f"{spec.d_s} + {spec.d_c} inputs and {spec.n_outputs} actions")
    if d_c == spec.d_c:
        b = z_bound(getattr(policy, "module_c", None))
        for where, box in (("the spec's context", spec.z_box), *((f"property {p.name!r}", p.z_box)
                                                                  for p in spec.properties)):
            if box.dim == d_c and not (np.all(box.lo <= -b) and np.all(box.hi >= b)):
                problems.append(f"Module C emits z in [-{b:g}, {b:g}]^{d_c}, but {where} quantifies z over "
                                f"[{float(np.max(box.lo)):g}, {float(np.min(box.hi)):g}] only: the certificate "
                                "would not cover every z it emits")
                break
    if problems:
        raise ConfigError("policy does not match the spec: " + "; ".join(problems))
