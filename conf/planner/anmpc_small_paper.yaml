# anmpc_small exactly as the paper states it: every robust departure off (planner.adaptive.robust.enabled
# = false; see docs/model-and-choices.md, "Robust adaptation"). Reported beside anmpc_small in the ablation.
defaults:
  - anmpc_small
  - _self_

name: anmpc_small_paper
adaptive:
  robust:
    enabled: false
