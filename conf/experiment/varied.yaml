# @package _global_
# Varied terrain (Section IV.C, Fig. 20): rubber ground into grass while tracking the Lemniscate
# of Gerono of eq. 36 over t ∈ [0, 32π], no artificial Δu. The paper gives no table for it; the
# report's table3 holds our indicators.
#   sphere-track run -m experiment=varied
defaults:
  - paper
  - override /trajectory: gerono
  - override /uncertainty: none

hydra:
  sweeper:
    params:
      terrain: varied
      planner: mpc,anmpc_small,anmpc_large,vanmpc
