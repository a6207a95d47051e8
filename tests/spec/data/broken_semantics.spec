; Deliberately broken: every line marked "<-" has a problem that
; `fearl-spec check` must report (tests/spec/test_validate.py, tests/cli/test_spec_cli.py).
(sensor s_x 0 1)
(sensor s_y 0.5 0.2)                          ; <- empty domain
(sensor s_x 0 2)                              ; <- duplicate sensor
(context z 8)
(actions (Right 0) (Left 1) (Up 2) (Down 3))

(property p1
  (when (in s_x 0.9 0.2))                     ; <- empty interval
  (forbid Right))

(property p2
  (when (and (<= s_x 1.5) (>= s_w 0)))        ; <- outside domain, undeclared sensor
  (forbid Jump))                              ; <- undeclared action

(property p1                                  ; <- duplicate property
  (when (<= s_x 0.1))
  (forbid Right Left Up Down))                ; <- forbids every action
