# vanmpc exactly as the paper states it: every robust departure off (planner.adaptive.robust.enabled
# = false; see docs/model-and-choices.md, "Robust adaptation"). Reported beside vanmpc in the ablation.
defaults:
  - vanmpc
  - _self_

name: vanmpc_paper
adaptive:
  robust:
    enabled: false
