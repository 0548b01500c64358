# AN-MPC with the paper's small constant step size (Section IV).
defaults:
  - shared/mpc@_here_
  - shared/adaptive@_here_
  - _self_

name: anmpc_small
kind: anmpc
step_size:
  Gamma: [0.5, 0.1]  # paper: AN-MPC (small step-size) Γ = (0.5, 0.1)
