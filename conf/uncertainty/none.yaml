# No artificial uncertainty: the command reaches the bottom controllers unchanged (Fig. 12 module off).
name: none
xi_v: 0.0     # Δv = xi_v · v_d
dq_r: 0.0     # Δq_r, rad
