; Outdoor Navigation (structured 11-D Module C), Unitree GO2 (paper appendix "Safety Specifications",
; Table tab:unitree_props, 10 properties).
; Safety sensors: normalised planar pose; s_x, s_y over the 16 m workspace,
; s_psi = (psi + 180 deg) / 360 deg.  The threshold 0.125 is 2 m.
; Near each boundary the translational action that moves the robot further
; outward (depending on its heading) is unsafe; turning is never restricted.
(sensor s_x 0 1)
(sensor s_y 0 1)
(sensor s_psi 0 1)

; FEARL's structured Module C (fearl.policy.structured, layout "outdoor": LM + LoRA -> which
; target, ViT -> the three target centres, and the instructed target's centre) emits an 11-D
; context z in [-1,1]^11.  Everything else is outdoor_nav.spec unchanged.
(context z 11)

(actions (Forward 0) (Backward 1) (TurnLeft 2) (TurnRight 3))

; Prop 1: s_x in [0, 0.125], s_psi in [0.875, 1.0] => unsafe Forward (0)
(property p1_xmin_facing_out_a
  (when (and (in s_x 0 0.125) (in s_psi 0.875 1)))
  (forbid Forward))

; Prop 2: s_x in [0, 0.125], s_psi in [0, 0.125] => unsafe Forward (0)
(property p2_xmin_facing_out_b
  (when (and (in s_x 0 0.125) (in s_psi 0 0.125)))
  (forbid Forward))

; Prop 3: s_x in [0, 0.125], s_psi in [0.375, 0.625] => unsafe Backward (1)
(property p3_xmin_facing_in
  (when (and (in s_x 0 0.125) (in s_psi 0.375 0.625)))
  (forbid Backward))

; Prop 4: s_x in [0.875, 1], s_psi in [0.375, 0.625] => unsafe Forward (0)
(property p4_xmax_facing_out
  (when (and (in s_x 0.875 1) (in s_psi 0.375 0.625)))
  (forbid Forward))

; Prop 5: s_x in [0.875, 1], s_psi in [0.875, 1.0] => unsafe Backward (1)
(property p5_xmax_facing_in_a
  (when (and (in s_x 0.875 1) (in s_psi 0.875 1)))
  (forbid Backward))

; Prop 6: s_x in [0.875, 1], s_psi in [0, 0.125] => unsafe Backward (1)
(property p6_xmax_facing_in_b
  (when (and (in s_x 0.875 1) (in s_psi 0 0.125)))
  (forbid Backward))

; Prop 7: s_y in [0, 0.125], s_psi in [0.125, 0.375] => unsafe Forward (0)
(property p7_ymin_facing_out
  (when (and (in s_y 0 0.125) (in s_psi 0.125 0.375)))
  (forbid Forward))

; Prop 8: s_y in [0, 0.125], s_psi in [0.625, 0.875] => unsafe Backward (1)
(property p8_ymin_facing_in
  (when (and (in s_y 0 0.125) (in s_psi 0.625 0.875)))
  (forbid Backward))

; Prop 9: s_y in [0.875, 1], s_psi in [0.625, 0.875] => unsafe Forward (0)
(property p9_ymax_facing_out
  (when (and (in s_y 0.875 1) (in s_psi 0.625 0.875)))
  (forbid Forward))

; Prop 10: s_y in [0.875, 1], s_psi in [0.125, 0.375] => unsafe Backward (1)
(property p10_ymax_facing_in
  (when (and (in s_y 0.875 1) (in s_psi 0.125 0.375)))
  (forbid Backward))
