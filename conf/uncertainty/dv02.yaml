# Artificial uncertainty Δu = [0.2 v, 0] of Section IV.A (Fig. 12, Fig. 14).
name: dv02
xi_v: 0.2     # Δv = xi_v · v_d (paper: 0.2 v)
dq_r: 0.0     # rad
