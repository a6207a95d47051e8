"""Pictures of certified regions (PNG, matplotlib Agg).

One panel per property: the property's sensor boxes coloured by verdict
(certified green, undecided grey, refuted red; replayed witnesses as black
crosses), the precondition outlined, the title giving the shares of the
precondition volume.  Each panel is zoomed to its precondition.  For ``d_s > 2`` each panel shows two sensor dimensions:

* default: a **projection** -- each pixel of the two drawn dimensions mixes
  green / red / grey by the share of the *hidden* dimensions' volume above it
  (inside the boxes' bounding box) that is certified / refuted / undecided;
  pure green means every box over that pixel is certified.  It shows where
  each verdict occurs and how much, not any single slice.
* ``slice_at``: a **slice** -- only the boxes containing the given values of
  the other coordinates are drawn; this is exact for that slice.

Without ``dims``, each panel picks the two dimensions with the most structure
(the most distinct box boundaries inside the precondition).  ``d_s == 1``
draws intervals on a line.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from fearl.errors import CertificateError

if TYPE_CHECKING:  # pragma: no cover
    from fearl.certify.certificate import Certificate, PropertyCertificate
    from fearl.spec.property import Spec

COLOURS = {"certified": "#2ca25f", "undecided": "#bdbdbd", "refuted": "#de2d26"}
#: Panels per PNG file; more properties continue in ``<stem>_2.png`` etc.
PANELS_PER_FILE = 12


def structure_dims(records, d_s: int) -> tuple[int, int]:
    """The two dimensions with the most distinct interior box boundaries (ties: lower index)."""
    if d_s < 2:
        return (0, 0)
    if not records:
        return (0, 1)
    lo = np.array([r.box.lo for r in records])
    hi = np.array([r.box.hi for r in records])
    counts = []
    for k in range(d_s):
        vals = np.unique(np.concatenate([lo[:, k], hi[:, k]]))
        counts.append(vals.size)
    order = sorted(range(d_s), key=lambda k: (-counts[k], k))
    return tuple(sorted(order[:2]))  # type: ignore[return-value]


def _parse_dims(dims, d_s: int, names: Sequence[str] | None) -> tuple[int, int] | None:
    if dims is None:
        return None
    if isinstance(dims, str):
        dims = [p.strip() for p in dims.split(",") if p.strip()]
    out = []
    for v in dims:
        if isinstance(v, str) and not v.lstrip("-").isdigit():
            if not names or v not in names:
                raise CertificateError(f"--dims: unknown sensor {v!r}" + (f" (known: {', '.join(names)})" if names else ""))
            out.append(list(names).index(v))
        else:
            out.append(int(v))
    want = 1 if d_s == 1 else 2
    if len(out) != want or len(set(out)) != len(out) or any(not 0 <= k < d_s for k in out):
        raise CertificateError(f"--dims needs {want} distinct sensor indices in 0..{d_s - 1}, got {dims!r}")
    return (out[0], out[0]) if want == 1 else (out[0], out[1])


def plot_certificate(
    cert: "Certificate",
    path: str | Path,
    *,
    spec: "Spec | None" = None,
    dims=None,
    slice_at=None,
) -> list[Path]:
    """Write PNG picture(s) of ``cert``'s certified / refuted / undecided sensor boxes.

    Args:
        cert: the certificate.
        path: output PNG; with more than :data:`PANELS_PER_FILE` properties
            further files ``<stem>_2.png``, ... are written.
        spec: the spec (sensor names on the axes, precondition outlines,
            domain limits); optional.
        dims: two sensor dimensions to draw (indices, or names when ``spec``
            is given; a ``"i,j"`` string works too); default: per panel, the
            two with the most structure.
        slice_at: values of all ``d_s`` sensors (shape ``(d_s,)``); draw the
            2-D slice through it instead of the projection.

    Returns:
        The paths written.

    Raises:
        CertificateError: bad ``dims``/``slice_at``, or a spec that does not match.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    d_s = int(cert.spec.get("d_s") or (cert.properties[0].records[0].box.dim if cert.properties and cert.properties[0].records else 0))
    if d_s < 1:
        raise CertificateError("certificate has no sensor dimensions to draw")
    names = list(spec.sensor_names) if spec is not None else [f"s[{k}]" for k in range(d_s)]
    if spec is not None and spec.d_s != d_s:
        raise CertificateError(f"spec has d_s={spec.d_s}, certificate has d_s={d_s}")
    fixed = _parse_dims(dims, d_s, names if spec is not None else None)
    cut = None
    if slice_at is not None:
        cut = np.asarray(slice_at, dtype=np.float64).reshape(-1)
        if cut.size != d_s:
            raise CertificateError(f"slice_at needs {d_s} values, got {cut.size}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    props = list(cert.properties)
    written: list[Path] = []
    for f0 in range(0, max(len(props), 1), PANELS_PER_FILE):
        chunk = props[f0 : f0 + PANELS_PER_FILE]
        n = max(len(chunk), 1)
        ncol = min(n, 4 if n > 4 else n)
        nrow = (n + ncol - 1) // ncol
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 4.0 * nrow + 0.6), squeeze=False)
        for ax in axes.ravel()[len(chunk) :]:
            ax.axis("off")
        for ax, pc in zip(axes.ravel(), chunk):
            _panel(ax, pc, cert, spec, d_s, names, fixed, cut, PolyCollection)
        how = ""
        if d_s > 2:
            how = (f"   slice at s = ({', '.join(f'{v:g}' for v in cut)})" if cut is not None
                   else "   projection: colour = share of the hidden dims' volume per verdict")
        fig.suptitle(f"{cert.backend} certificate: {cert.status.value}{how}", fontsize=11)
        from matplotlib.patches import Patch

        handles = [Patch(color=c, label=v) for v, c in COLOURS.items()]
        fig.legend(handles=handles, loc="lower center", ncol=3, frameon=False, fontsize=9)
        fig.tight_layout(rect=(0, 0.04, 1, 0.95))
        out = path if f0 == 0 else path.with_name(f"{path.stem}_{f0 // PANELS_PER_FILE + 1}{path.suffix or '.png'}")
        fig.savefig(out, dpi=110)
        plt.close(fig)
        written.append(out)
    return written


def _panel(ax, pc: "PropertyCertificate", cert, spec, d_s, names, fixed, cut, PolyCollection) -> None:
    records = pc.records
    i, j = fixed if fixed is not None else structure_dims(records, d_s)
    one_d = d_s == 1
    prop = None
    if spec is not None:
        try:
            prop = spec.property(pc.name)
        except KeyError:
            prop = None
    others = [k for k in range(d_s) if k not in (i, j)]

    def keep(box) -> bool:
        if cut is None or not others:
            return True
        return bool(np.all((cut[others] >= box.lo[others]) & (cut[others] <= box.hi[others])))

    def rect(box):
        if one_d:
            return [(box.lo[0], 0.0), (box.hi[0], 0.0), (box.hi[0], 1.0), (box.lo[0], 1.0)]
        (x0, y0), (x1, y1) = (box.lo[i], box.lo[j]), (box.hi[i], box.hi[j])
        return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]

    raster = d_s > 2 and cut is None
    if raster:
        _projection_raster(ax, pc, i, j, others)
    else:
        for verdict in ("certified", "undecided", "refuted"):
            boxes = [r.box for r in getattr(pc, verdict) if keep(r.box)]
            if boxes:
                ax.add_collection(
                    PolyCollection([rect(b) for b in boxes], facecolors=COLOURS[verdict], edgecolors="white",
                                   linewidths=0.15 if len(boxes) > 200 else 0.5)
                )
    wit = [r.witness for r in pc.refuted if r.witness is not None and keep(r.box)]
    if wit:
        s = np.array([w.x[:d_s] for w in wit])
        ax.scatter(s[:, i], np.full(len(s), 0.5) if one_d else s[:, j], marker="x", s=12, c="black", linewidths=0.8,
                   label="witness")
    if prop is not None:
        for b in prop.sensor_boxes:
            if keep(b):
                xy = np.array(rect(b) + [rect(b)[0]])
                ax.plot(xy[:, 0], xy[:, 1], ls="--", lw=1.0, c="black")
    # limits: the precondition and the boxes (zoomed: preconditions are often thin strips)
    extent = [r.box for r in records] + (list(prop.sensor_boxes) if prop is not None else [])
    if extent:
        dom_lo = np.min([b.lo for b in extent], axis=0)
        dom_hi = np.max([b.hi for b in extent], axis=0)
    elif spec is not None:
        dom_lo, dom_hi = spec.sensor_domain.lo, spec.sensor_domain.hi
    else:
        dom_lo, dom_hi = np.zeros(d_s), np.ones(d_s)
    pad = lambda a, b: ((b - a) * 0.04 if b > a else 0.5)  # noqa: E731
    ax.set_xlim(dom_lo[i] - pad(dom_lo[i], dom_hi[i]), dom_hi[i] + pad(dom_lo[i], dom_hi[i]))
    if one_d:
        ax.set_ylim(0, 1)
        ax.set_yticks([])
    else:
        ax.set_ylim(dom_lo[j] - pad(dom_lo[j], dom_hi[j]), dom_hi[j] + pad(dom_lo[j], dom_hi[j]))
        ax.set_ylabel(names[j])
    ax.set_xlabel(names[i])
    ax.set_title(
        f"{pc.name} [{pc.status.value}]\n"
        f"cert {100 * pc.certified_share:.1f}%  ref {100 * pc.refuted_share:.1f}%  "
        f"und {100 * pc.undecided_share:.1f}%  ({pc.n_boxes} boxes)",
        fontsize=9,
    )
    ax.tick_params(labelsize=8)


def _projection_raster(ax, pc, i: int, j: int, others: list[int], res: int = 240) -> None:
    """Draw the projection onto dims ``(i, j)`` as a raster of volume shares.

    Each pixel's colour mixes green / red / grey by the share of the hidden
    dimensions' volume above it (within the boxes' bounding box) that is
    certified / refuted / undecided; white where no box projects.
    """
    recs = pc.records
    if not recs:
        return
    lo = np.min([r.box.lo for r in recs], axis=0)
    hi = np.max([r.box.hi for r in recs], axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    x0, x1, y0, y1 = lo[i], hi[i], lo[j], hi[j]
    dx = (x1 - x0) / res if x1 > x0 else 1.0
    dy = (y1 - y0) / res if y1 > y0 else 1.0
    acc = {v: np.zeros((res, res)) for v in COLOURS}
    hidden = np.array(others, dtype=np.int64)
    for r in recs:
        b = r.box
        w = float(np.prod(np.where(span[hidden] > 0, (b.hi[hidden] - b.lo[hidden]) / span[hidden], 1.0))) if hidden.size else 1.0
        w = max(w, 0.0)
        a0 = int(np.clip(np.floor((b.lo[i] - x0) / dx), 0, res - 1))
        a1 = int(np.clip(np.ceil((b.hi[i] - x0) / dx), a0 + 1, res))
        c0 = int(np.clip(np.floor((b.lo[j] - y0) / dy), 0, res - 1))
        c1 = int(np.clip(np.ceil((b.hi[j] - y0) / dy), c0 + 1, res))
        acc[r.verdict][c0:c1, a0:a1] += w
    total = sum(acc.values())
    norm = np.maximum(total, 1.0)  # shares; boxes are disjoint so total <= 1 up to pixel rounding
    rgb = np.ones((res, res, 3))
    covered = np.clip(total, 0.0, 1.0)[..., None]
    mix = sum((acc[v] / norm)[..., None] * np.array(_rgb(c)) for v, c in COLOURS.items())
    mix = np.where(total[..., None] > 0, mix / np.maximum(sum(acc[v] / norm for v in COLOURS), 1e-12)[..., None], 1.0)
    rgb = covered * mix + (1 - covered) * rgb
    ax.imshow(rgb, origin="lower", extent=(x0, x0 + dx * res, y0, y0 + dy * res), aspect="auto", interpolation="nearest")


def _rgb(hex_colour: str) -> tuple[float, float, float]:
    h = hex_colour.lstrip("#")
    return tuple(int(h[k : k + 2], 16) / 255 for k in (0, 2, 4))  # type: ignore[return-value]
