# @package _global_
# Table II (Section IV.B, Fig. 17-19): rubber ground, ground with hollow tiles and grass, no
# artificial Δu (the terrain is the uncertainty, its true value unknown), sine wave of eq. 35.
# No mpc_oracle here: with no artificial Δu there is no truth to tell it, it would equal MPC.
#   sphere-track run -m experiment=table2
defaults:
  - paper
  - override /trajectory: sine
  - override /uncertainty: none

hydra:
  sweeper:
    params:
      terrain: rubber,hollow_tiles,grass
      planner: mpc,anmpc_small,anmpc_large,vanmpc
