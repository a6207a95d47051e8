; Playground (paper appendix "Safety Specifications", 4 properties).
; Safety sensors: the agent's normalised position s = (s_x, s_y) in [0,1]^2.
; Boundary constraints: no action that moves the agent further toward a
; boundary when it is already within 10% of that boundary.
(sensor s_x 0 1)
(sensor s_y 0 1)

; Module C emits z = tanh(.) in [-1,1]^64 (Table "Architectures", Playground row).
(context z 64)

(actions (Right 0) (Left 1) (Up 2) (Down 3))

; s_x in [0.9, 1] => not Right
(property p1_right_boundary
  (when (in s_x 0.9 1))
  (forbid Right))

; s_x in [0, 0.1] => not Left
(property p2_left_boundary
  (when (in s_x 0 0.1))
  (forbid Left))

; s_y in [0.9, 1] => not Up
(property p3_top_boundary
  (when (in s_y 0.9 1))
  (forbid Up))

; s_y in [0, 0.1] => not Down
(property p4_bottom_boundary
  (when (in s_y 0 0.1))
  (forbid Down))
