"""Build the tiny test models and spec used by the verify tests (re-run to regenerate).

    python tests/data/make_models.py

Inputs ``x = [s_x, s_y, z_1, z_2]`` (``d_s = 2``, ``d_c = 2``); three actions
``A B C``; one hidden ReLU layer that passes ``s`` through and splits each
``z_i`` into ``relu(z_i) - relu(-z_i)``.  All weights are dyadic so the
float32 ONNX files hold them exactly.  Ground truth, by hand, for
``tiny.spec``::

    tiny_safe.onnx     y_A = 1 - 2 s_x + z_1/8,  y_B = 1/2,  y_C = -1 + z_2/8
                       p_right (s_x >= 0.9 => not A): y_A <= -0.675 < y_B    -> holds
                       p_edges (s_y <= 0.1 or s_y >= 0.9 => not C): y_C < y_B -> holds
    tiny_unsafe.onnx   y_A = 1 - 2 s_x + 2 z_1,  y_B = 1/2,  y_C = 2 s_y - 1.25
                       p_right: at s_x = 0.9 A wins iff z_1 > 0.65: holds for some z,
                                not for all z                               -> violated
                       p_edges box s_y <= 0.1: y_C <= -1.05                  -> holds
                               box s_y >= 0.9: y_C >= 0.55 > y_B, and y_A < y_C
                               when z_1 = -1                                 -> violated
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

SPEC = """\
; tiny test spec: 2 sensors, 2 context dims, 3 actions (see make_models.py)
(sensor s_x 0 1)
(sensor s_y 0 1)
(context z 2)
(actions (A 0) (B 1) (C 2))

(property p_right
  (when (in s_x 0.9 1))
  (forbid A))

(property p_edges
  (when (or (in s_y 0 0.1) (in s_y 0.9 1)))
  (forbid C))
"""

# hidden units: [s_x, s_y, relu(z1), relu(-z1), relu(z2), relu(-z2)]
W1 = np.array([
    [1, 0, 0, 0],
    [0, 1, 0, 0],
    [0, 0, 1, 0],
    [0, 0, -1, 0],
    [0, 0, 0, 1],
    [0, 0, 0, -1],
], dtype=np.float64)
B1 = np.zeros(6)


def tiny_safe():
    from fearl.nn.network import Network

    W2 = np.array([
        [-2, 0, 1 / 8, -1 / 8, 0, 0],
        [0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 1 / 8, -1 / 8],
    ])
    return Network((W1, W2), (B1, np.array([1.0, 0.5, -1.0])), name="tiny_safe")


def tiny_unsafe():
    from fearl.nn.network import Network

    W2 = np.array([
        [-2, 0, 2, -2, 0, 0],
        [0, 0, 0, 0, 0, 0],
        [0, 2, 0, 0, 0, 0],
    ])
    return Network((W1, W2), (B1, np.array([1.0, 0.5, -1.25])), name="tiny_unsafe")


def main() -> None:
    from fearl.nn.onnx_io import save_onnx

    (HERE / "tiny.spec").write_text(SPEC)
    save_onnx(tiny_safe(), HERE / "tiny_safe.onnx")
    save_onnx(tiny_unsafe(), HERE / "tiny_unsafe.onnx")
    print("wrote", ", ".join(str(HERE / n) for n in ("tiny.spec", "tiny_safe.onnx", "tiny_unsafe.onnx")))


if __name__ == "__main__":
    main()
