# AN-MPC with the paper's large constant step size (Section IV).
defaults:
  - shared/mpc@_here_
  - shared/adaptive@_here_
  - _self_

name: anmpc_large
kind: anmpc
step_size:
  Gamma: [1.0, 0.1]  # paper: AN-MPC (large step-size) Γ = (1.0, 0.1)
