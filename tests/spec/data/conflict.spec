; Two overlapping properties that together forbid both actions: an error
; unless (option conflicts warn) is given.
(sensor s_x 0 1)
(actions (Left 0) (Right 1))

(property left_wall
  (when (<= s_x 0.3))
  (forbid Left))

(property right_wall
  (when (>= s_x 0.2))
  (forbid Right))
