# anmpc_large exactly as the paper states it: every robust departure off (planner.adaptive.robust.enabled
# = false; see docs/model-and-choices.md, "Robust adaptation"). Reported beside anmpc_large in the ablation.
defaults:
  - anmpc_large
  - _self_

name: anmpc_large_paper
adaptive:
  robust:
    enabled: false
