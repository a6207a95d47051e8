; Toy spec for tests/test_regress.py: a 2-D position, a 1-D context, four moves.
; The toy network (built in the test) scores Right = 0.5 - s_x + 0.05 z, Left = s_x - 0.5,
; Up = 0.5 - s_y, Down = s_y - 0.5: it never moves into a wall, so both properties hold.
(sensor s_x 0 1)
(sensor s_y 0 1)
(context z 1)
(actions (Right 0) (Left 1) (Up 2) (Down 3))

(property right_wall
  (when (in s_x 0.9 1))
  (forbid Right))

(property top_wall
  (when (in s_y 0.9 1))
  (forbid Up))
