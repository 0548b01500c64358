# VAN-MPC: AN-MPC with the variable step size Γ_i = min(a_i ζ̄_i² + b_i, c_i) (eq. 30).
defaults:
  - shared/mpc@_here_
  - shared/adaptive@_here_
  - _self_

name: vanmpc
kind: vanmpc
step_size:  # the paper's (a_v, b_v, c_v; a_qr, b_qr, c_qr) = (8, 0.3, 1.5; 0.3, 0.06, 0.15)
  a: [8.0, 0.3]   # growth of Γ with the uncompensated-uncertainty level ζ̄ (paper)
  b: [0.3, 0.06]  # Γ at ζ̄ = 0: slow, stable learning once compensated (paper)
  c: [1.5, 0.15]  # cap on Γ: fast but bounded learning for large ζ̄ (paper)
