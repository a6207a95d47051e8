; Playground with the planning Module C (same 4 properties as playground.spec, context z of 4).
; Safety sensors: the agent's normalised position s = (s_x, s_y) in [0,1]^2.
; Boundary constraints: no action that moves the agent further toward a
; boundary when it is already within 10% of that boundary.
(sensor s_x 0 1)
(sensor s_y 0 1)

; Module C is FEARL's planner (layout "playground_plan", fearl/policy/playground_plan.py): z in [-1,1]^4,
; per move Right, Left, Up, Down +1 / 0 / -1 down / level / up the planned potential. The properties are
; the paper's four, unchanged; they must hold for every z in the box (it contains every z Module C emits).
(context z 4)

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
