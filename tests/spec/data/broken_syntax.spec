; Deliberately broken syntax: a bad number, an unknown form, a stray ')'
; and an unclosed '(' (all reported in one run).
(sensor s_x 0 1.2.3)
(sensor s_y 0 1))
(sensorz s_z 0 1)
(actions (Right 0) (Left 1))
(property p1
  (when (in s_x 0.9 1))
  (forbid Right)
