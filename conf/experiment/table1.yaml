# @package _global_
# Table I (Section IV.A, Fig. 13-16): the flat tiled floor with the artificial Δu of Fig. 12
# (none, 0.2v, 0.4v), the sine wave of eq. 35 over t ∈ [0, 12π], the paper's four planners.
# mpc_oracle is ours, not the paper's: MPC told the true Δu, a lower bound (labelled as such in
# the report and never bolded).
#   sphere-track run -m experiment=table1
defaults:
  - paper
  - override /terrain: flat
  - override /trajectory: sine

hydra:
  sweeper:
    params:
      uncertainty: none,dv02,dv04
      planner: mpc,anmpc_small,anmpc_large,vanmpc,mpc_oracle
