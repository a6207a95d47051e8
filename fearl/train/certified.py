"""Certified (IBP) training term: make Module S provably safe for EVERY context z.

Sampling ``z`` (even adversarially) trains a network that is safe for typical
contexts; the verifiers, however, quantify over all of the spec's context box ``Z``
(``[-1, 1]^d_c`` unless the spec declares other bounds).
This term bounds the network soundly with interval bound propagation (IBP,
Gowal et al. 2018) over random sub-boxes ``B`` of each property's precondition
times the **whole** context box ``Z`` and penalises

    relu( min_{b allowed} ub_{B x Z}(y_a - y_b) + margin )   for every forbidden a,

i.e. it asks that on all of ``B x Z`` some allowed action provably beats every
forbidden one.  When the loss is 0 for a sub-box, IBP (and so CROWN, which is
at least as tight after intersection) proves the box safe for all z.

The context radius ``r`` is ramped from 0 to 1 (the usual IBP curriculum), so the
task is learnt first: radius ``r`` bounds over ``Z`` shrunk by ``r`` about its centre.  torch is imported lazily by the caller.
"""

from __future__ import annotations

import numpy as np


class IBPSpecLoss:
    """IBP spec loss over (sub-box of precondition) x Z for the ``forbid`` properties.

    Args:
        spec: the :class:`~fearl.spec.property.Spec` (its ``forbid`` properties are used).
        d_z: context inputs of the *trained* network (may be fewer than ``spec.d_c``
            when the shipped network is padded with zero-weight inputs).
        torch: the torch module.
        samples: sub-boxes per property per call.
        min_log2, max_log2: sub-box side = precondition side x 2^-k, k uniform
            in ``[min_log2, max_log2]``.
    """

    def __init__(self, spec, d_z: int, torch, *, samples: int = 256, min_log2: int = 1, max_log2: int = 6):
        self.torch = torch
        self.d_s = spec.d_s
        self.d_z = d_z
        self.samples = samples
        self.min_log2, self.max_log2 = min_log2, max_log2
        # the spec's context box Z (first d_z coordinates): z_radius r trains on zc +- r zh
        zb = spec.z_box
        if d_z > zb.dim:
            raise ValueError(f"IBPSpecLoss: d_z {d_z} exceeds the spec's context dimension {zb.dim}")
        z_lo = np.asarray(zb.lo, dtype=np.float64).reshape(-1)[:d_z]
        z_hi = np.asarray(zb.hi, dtype=np.float64).reshape(-1)[:d_z]
        self.zc = torch.tensor((z_lo + z_hi) / 2, dtype=torch.float64)
        self.zh = torch.tensor((z_hi - z_lo) / 2, dtype=torch.float64)
        n = spec.n_outputs
        self.props = []
        for p in spec.properties:
            forb = p.unsafe.forbidden_actions
            if not forb:
                continue
            allowed = [b for b in range(n) if b not in forb]
            if not allowed:
                continue
            C = torch.zeros(len(forb), len(allowed), n, dtype=torch.float64)
            for i, a in enumerate(forb):
                for j, b in enumerate(allowed):
                    C[i, j, a] = 1.0
                    C[i, j, b] = -1.0
            lo = torch.tensor(np.stack([b.lo for b in p.sensor_boxes]), dtype=torch.float64)
            hi = torch.tensor(np.stack([b.hi for b in p.sensor_boxes]), dtype=torch.float64)
            self.props.append((lo, hi, C))

    def z_bounds(self, n: int, z_radius: float):
        """``(lo, hi)`` of the context part, ``zc -+ r zh`` (``Z`` itself at ``r = 1``), each ``(n, d_z)``."""
        r = float(z_radius)
        return ((self.zc - r * self.zh).expand(n, self.d_z), (self.zc + r * self.zh).expand(n, self.d_z))

    def upper_gaps(self, linears, s_lo, s_hi, z_radius: float, C):
        """IBP upper bounds of ``C y`` over ``[s_lo, s_hi] x`` (``Z`` shrunk about its centre by ``r``):
        shape ``(N, F, A)``."""
        t = self.torch
        zl, zu = self.z_bounds(s_lo.shape[0], z_radius)
        lo, hi = t.cat([s_lo, zl], 1), t.cat([s_hi, zu], 1)
        for lin in linears[:-1]:
            mid, rad = (lo + hi) / 2, (hi - lo) / 2
            mid = mid @ lin.weight.T + lin.bias
            rad = rad @ lin.weight.abs().T
            lo, hi = t.relu(mid - rad), t.relu(mid + rad)
        # last layer folded into the spec rows (tighter than bounding y first)
        W = t.einsum("fao,oh->fah", C, linears[-1].weight)
        b = t.einsum("fao,o->fa", C, linears[-1].bias)
        mid, rad = (lo + hi) / 2, (hi - lo) / 2
        return t.einsum("nh,fah->nfa", mid, W) + t.einsum("nh,fah->nfa", rad, W.abs()) + b

    def crown_upper_gaps(self, linears, s_lo, s_hi, z_radius: float, C):
        """CROWN-IBP upper bounds of ``C y`` (IBP for hidden pre-activations, one
        linear back-substitution from the spec rows; Zhang et al. 2020).  Shape ``(N, F, A)``."""
        t = self.torch
        n = s_lo.shape[0]
        zl, zu = self.z_bounds(n, z_radius)
        x_lo, x_hi = t.cat([s_lo, zl], 1), t.cat([s_hi, zu], 1)
        pre = []  # IBP pre-activation bounds of every hidden layer
        lo, hi = x_lo, x_hi
        for lin in linears[:-1]:
            mid, rad = (lo + hi) / 2, (hi - lo) / 2
            mid = mid @ lin.weight.T + lin.bias
            rad = rad @ lin.weight.abs().T
            pre.append((mid - rad, mid + rad))
            lo, hi = t.relu(mid - rad), t.relu(mid + rad)
        lam = t.einsum("fao,oh->fah", C, linears[-1].weight).unsqueeze(0).expand(n, -1, -1, -1)
        bias = t.einsum("fao,o->fa", C, linears[-1].bias).unsqueeze(0).expand(n, -1, -1)
        for lin, (l, u) in zip(reversed(linears[:-1]), reversed(pre)):
            # ReLU relaxation for an UPPER bound of lam . relu(v):
            #   lam >= 0 -> upper line  relu(v) <= su (v - l)   (su = u/(u-l) if unstable)
            #   lam <  0 -> lower line  relu(v) >= sl v          (adaptive slope 0/1)
            unstable = (l < 0) & (u > 0)
            su = t.where(u <= 0, t.zeros_like(u), t.where(l >= 0, t.ones_like(u), u / (u - l).clamp_min(1e-12)))
            icpt = t.where(unstable, -su * l, t.zeros_like(u))
            sl = t.where(l >= 0, t.ones_like(u), t.where(unstable & (u > -l), t.ones_like(u), t.zeros_like(u)))
            lam_pos, lam_neg = lam.clamp_min(0), lam.clamp_max(0)
            bias = bias + t.einsum("nfah,nh->nfa", lam_pos, icpt)
            lam = lam_pos * su[:, None, None, :] + lam_neg * sl[:, None, None, :]
            bias = bias + t.einsum("nfah,h->nfa", lam, lin.bias)
            lam = t.einsum("nfah,hi->nfai", lam, lin.weight)
        mid, rad = (x_lo + x_hi) / 2, (x_hi - x_lo) / 2
        crown = t.einsum("nfai,ni->nfa", lam, mid) + t.einsum("nfai,ni->nfa", lam.abs(), rad) + bias
        return crown

    def __call__(self, linears, z_radius: float, margin: float, generator, method: str = "crown-ibp"):
        t = self.torch
        total = t.zeros((), dtype=t.float64)
        for lo, hi, C in self.props:
            k = t.randint(len(lo), (self.samples,), generator=generator)
            L, H = lo[k], hi[k]
            frac = 2.0 ** (-t.randint(self.min_log2, self.max_log2 + 1, (self.samples, 1), generator=generator).double())
            w = (H - L) * frac
            c = L + t.rand(self.samples, self.d_s, generator=generator, dtype=t.float64) * (H - L)
            s_lo, s_hi = t.maximum(L, c - w / 2), t.minimum(H, c + w / 2)
            ub = self.upper_gaps(linears, s_lo, s_hi, z_radius, C)
            if method == "crown-ibp":
                ub = t.minimum(ub, self.crown_upper_gaps(linears, s_lo, s_hi, z_radius, C))
            robust = ub.min(dim=2).values
            total = total + t.relu(robust + margin).mean()
        return total
