# Plain MPC (MHH's planner): eq. 24 with Δû = 0.
defaults:
  - shared/mpc@_here_
  - _self_

name: mpc
kind: mpc  # no adaptation, nominal flat-floor model (eq. 2)
