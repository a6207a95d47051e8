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
