# @package _global_
# What every sweep of the paper's Section IV shares: local parallel jobs (hydra-joblib-launcher, one
# process per job, no shared state) and no per-run progress bar (parallel bars would interleave).
#
# The paper's whole set is the UNION of three Cartesian products (table1, table2, varied), and
# Hydra's basic sweeper sweeps exactly one product, so this file holds no sweep of its own:
# `sphere-track paper` runs the three sweeps one after the other into one output dir and builds
# the report. Each of them includes this file, so e.g. `sphere-track run -m experiment=table1`.
defaults:
  - override /hydra/launcher: joblib

progress: false
seed: 0

hydra:
  launcher:
    n_jobs: 2   # `sphere-track paper --jobs N` (or hydra.launcher.n_jobs=N) changes it
