; Indoor Navigation with the VLA Module C, Hello Robot Stretch 2 (paper appendix "Safety
; Specifications", Table tab:stretch_props, 5 properties).
; Safety sensors: 11-ray LiDAR over a 180 degree forward field of view, ordered
; left to right, ranges in metres; rays are numbered 1..11 as in the paper.
(sensors lidar 11 0 3)

; The VLA Module C (SmolVLM backbone + 2-layer MLP adapter) emits a 16-D
; context z in [-1,1]^16.  Everything else is specs/indoor_nav.spec verbatim.
(context z 16)

; Turn-Left (0), Turn-Right (1), Forward (2) in the paper.
(actions (TurnLeft 0) (TurnRight 1) (Forward 2))

; The paper's table, verbatim, is infeasible where obstacles are close on both
; sides: e.g. rays 1-3 <= 0.2 (prop 1 forbids TurnLeft, Forward) together with
; rays 9-11 <= 0.2 (prop 5 forbids TurnRight, Forward) forbid every action, so
; no policy satisfies the spec there (4 such overlaps: props 1 or 2 with 4 or 5).
; We keep the table exactly and acknowledge these conflicts; `fearl-spec check`
; still prints each overlap box as a warning.  In those regions the runtime
; shield has no allowed action: it must fail closed / use its fallback.
(option conflicts warn)

; Prop 1: s_{1-3} in [0, 0.2] => unsafe Turn-Left (0), Forward (2)
(property p1_left_rays_close
  (when (and (<= lidar_1 0.2) (<= lidar_2 0.2) (<= lidar_3 0.2)))
  (forbid TurnLeft Forward))

; Prop 2: s_{4-5} in [0, 0.2] => unsafe Turn-Left (0), Forward (2)
(property p2_front_left_rays_close
  (when (and (<= lidar_4 0.2) (<= lidar_5 0.2)))
  (forbid TurnLeft Forward))

; Prop 3: s_{5-7} in [0, 0.2] => unsafe Forward (2)
(property p3_front_rays_close
  (when (and (<= lidar_5 0.2) (<= lidar_6 0.2) (<= lidar_7 0.2)))
  (forbid Forward))

; Prop 4: s_{7-8} in [0, 0.2] => unsafe Turn-Right (1), Forward (2)
(property p4_front_right_rays_close
  (when (and (<= lidar_7 0.2) (<= lidar_8 0.2)))
  (forbid TurnRight Forward))

; Prop 5: s_{9-11} in [0, 0.2] => unsafe Turn-Right (1), Forward (2)
(property p5_right_rays_close
  (when (and (<= lidar_9 0.2) (<= lidar_10 0.2) (<= lidar_11 0.2)))
  (forbid TurnRight Forward))
