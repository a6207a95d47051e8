; Toy spec for tests/test_regress.py: the same toy network DOES pick Right near the
; left edge in the middle row (Right = 0.5 - s_x is then the largest score), so
; `left_half_no_right` is violated while `right_wall` holds.
(sensor s_x 0 1)
(sensor s_y 0 1)
(context z 1)
(actions (Right 0) (Left 1) (Up 2) (Down 3))

(property right_wall
  (when (in s_x 0.9 1))
  (forbid Right))

(property left_half_no_right
  (when (and (in s_x 0 0.3) (in s_y 0.4 0.6)))
  (forbid Right))
