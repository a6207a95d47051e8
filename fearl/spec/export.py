"""VNN-LIB writer: one standard VNN-LIB file per (property, precondition box).

Inputs are ``X_0 .. X_{d_s-1}`` (safety sensors, spec order) then
``X_{d_s} .. X_{d_s+d_c-1}`` (context ``z``, bounded by the property's z box),
so any VNN-LIB verifier checks the FEARL "for every z" property on the same
network.  Outputs are ``Y_0 .. Y_{m-1}``.  The file asserts the *unsafe* set
(VNN-LIB polarity: the verifier searches for a satisfying input, i.e. a
violation): ``(assert (or (and ...) ...))``, one ``and`` per unsafe polytope.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from fearl.errors import SpecError
from fearl.spec.validate import fmt_num


def _term(c: float, j: int) -> str:
    if c == 1:
        return f"Y_{j}"
    return f"(* {fmt_num(c)} Y_{j})"


def _row(a: np.ndarray, b: float) -> str:
    """``a . y <= b`` in the simplest VNN-LIB form (``(<= Y_i Y_j)`` when possible)."""
    nz = [j for j in range(a.shape[0]) if a[j] != 0]
    if len(nz) == 2 and b == 0 and sorted(a[nz].tolist()) == [-1.0, 1.0]:
        i, j = (nz[0], nz[1]) if a[nz[0]] == 1 else (nz[1], nz[0])
        return f"(<= Y_{i} Y_{j})"  # y_i - y_j <= 0
    if len(nz) == 1 and abs(a[nz[0]]) == 1:
        j = nz[0]
        return f"(<= Y_{j} {fmt_num(b)})" if a[j] == 1 else f"(>= Y_{j} {fmt_num(-b)})"
    if not nz:  # 0 <= b: true or false everywhere
        return "(<= Y_0 Y_0)" if b >= 0 else "(<= 1 0)"
    terms = [_term(float(a[j]), j) for j in nz]
    lhs = terms[0] if len(terms) == 1 else "(+ " + " ".join(terms) + ")"
    return f"(<= {lhs} {fmt_num(b)})"


def property_to_vnnlib(spec, prop, index: int = 0) -> str:
    """VNN-LIB text for precondition box ``index`` of ``prop`` (a lowered Property of ``spec``)."""
    box = prop.sensor_boxes[index]
    full = box.concat(prop.z_box)
    n_in, n_out = full.dim, spec.n_outputs
    lines = [
        f"; FEARL export: spec {spec.source or '<string>'} (digest {spec.digest[:16] or 'n/a'})",
        f"; property {prop.name}, precondition box {index + 1} of {len(prop.sensor_boxes)}",
        f"; inputs X_0..X_{spec.d_s - 1} = sensors ({', '.join(spec.sensor_names)})" if spec.d_s else "; no sensors",
        (f"; inputs X_{spec.d_s}..X_{n_in - 1} = context z (universally quantified)" if spec.d_c
         else "; no context inputs"),
        f"; outputs Y_0..Y_{n_out - 1} = {', '.join(spec.output_names)}",
        "; the assertion on Y is the UNSAFE set (sat = property violated)",
        "",
    ]
    lines += [f"(declare-const X_{i} Real)" for i in range(n_in)]
    lines.append("")
    lines += [f"(declare-const Y_{j} Real)" for j in range(n_out)]
    lines.append("")
    for i in range(n_in):
        lines.append(f"(assert (>= X_{i} {fmt_num(full.lo[i])}))")
        lines.append(f"(assert (<= X_{i} {fmt_num(full.hi[i])}))")
    lines.append("")
    conj = []
    for p in prop.unsafe.polytopes:
        rows = [_row(p.A[r], float(p.b[r])) for r in range(p.A.shape[0])] or ["(<= Y_0 Y_0)"]
        conj.append("    (and " + " ".join(rows) + ")")
    if not conj:
        lines.append("; nothing is unsafe: an unsatisfiable assertion")
        lines.append("(assert (<= 1 0))")
    else:
        lines.append("(assert (or\n" + "\n".join(conj) + "\n))")
    return "\n".join(lines) + "\n"


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def export_vnnlib(spec, out_dir, model: str | None = None, timeout_s: float = 60.0) -> list[Path]:
    """Write every (property, box) of ``spec`` as VNN-LIB, plus a VNN-COMP ``instances.csv``.

    ``out_dir`` becomes a benchmark folder the competition's tools accept:
    ``instances.csv`` has one ``onnx,vnnlib,timeout`` line per file, both
    paths **relative to** ``out_dir`` (no absolute paths, no ``..``).  The
    network is copied into ``out_dir/onnx/`` unless it already lies inside
    ``out_dir``.

    Args:
        spec: a lowered Spec.
        out_dir: created if missing.
        model: the ONNX network (``.onnx`` / ``.onnx.gz``) the instances are
            about.  Without it only the VNN-LIB files are written (an
            ``instances.csv`` must name its network).
        timeout_s: per-instance timeout, the third column (finite, > 0).

    Returns:
        The VNN-LIB paths written, in spec order.

    Raises:
        SpecError: bad timeout, missing or non-ONNX model, or ``out_dir``
            cannot be created or written.
    """
    import math
    import shutil

    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or not math.isfinite(timeout_s) \
            or timeout_s <= 0:
        raise SpecError(f"instances.csv timeout must be a finite number of seconds > 0, got {timeout_s!r}")
    if model is not None:
        model_path = Path(model)
        if not (model_path.name.endswith(".onnx") or model_path.name.endswith(".onnx.gz")):
            raise SpecError(f"{model_path}: instances.csv needs an ONNX network (.onnx or .onnx.gz)")
        if not model_path.is_file():
            raise SpecError(f"{model_path}: no such ONNX file (instances.csv must name an existing network)")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SpecError(f"{out}: cannot create export directory ({exc.strerror})") from None
    onnx_rel = ""
    if model is not None:
        try:
            onnx_rel = model_path.resolve().relative_to(out.resolve()).as_posix()
        except ValueError:  # outside the folder: ship a copy
            dest = out / "onnx" / model_path.name
            try:
                dest.parent.mkdir(exist_ok=True)
                shutil.copyfile(model_path, dest)
            except OSError as exc:
                raise SpecError(f"{dest}: cannot copy the network ({exc.strerror})") from None
            onnx_rel = f"onnx/{model_path.name}"
    stem = Path(spec.source).name.split(".")[0] if spec.source else "spec"
    paths, rows = [], []
    for prop in spec.properties:
        for k in range(len(prop.sensor_boxes)):
            name = f"{_safe(stem)}_{_safe(prop.name)}_{k + 1}.vnnlib"
            path = out / name
            try:
                path.write_text(property_to_vnnlib(spec, prop, k), encoding="utf-8")
            except OSError as exc:
                raise SpecError(f"{path}: cannot write ({exc.strerror})") from None
            paths.append(path)
            rows.append(f"{onnx_rel},{name},{fmt_num(float(timeout_s))}")
    csv = out / "instances.csv"
    if model is None:
        csv.unlink(missing_ok=True)  # an old one would name another network
        return paths
    try:
        csv.write_text("\n".join(rows) + ("\n" if rows else ""), encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"{csv}: cannot write ({exc.strerror})") from None
    return paths
