# Oracle MPC (not in the paper): the model is told the artificial module's TRUE Δu = [xi_v·v, dq_r]
# (taken from the run's uncertainty config), a lower bound for what adaptation can reach.
defaults:
  - shared/mpc@_here_
  - _self_

name: mpc_oracle
kind: oracle  # make_planner needs uncertainty={xi_v, dq_r}
