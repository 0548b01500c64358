# Artificial uncertainty Δu = [0.4 v, 0] of Section IV.A (Fig. 12, Fig. 15).
name: dv04
xi_v: 0.4     # Δv = xi_v · v_d (paper: 0.4 v)
dq_r: 0.0     # rad
