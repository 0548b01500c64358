# @package _global_
# What every sweep of the paper's Section IV shares: no per-run progress bar (parallel bars would
# interleave) and seed 0. The launcher is not fixed here, so a sweep runs on any of them:
# `run --jobs N` (joblib), hydra/launcher=slurm or local.
#
# The paper's whole set is the UNION of three Cartesian products (table1, table2, varied), and
# Hydra's basic sweeper sweeps exactly one product, so this file holds no sweep of its own:
# `sphere-track paper` runs the jobs of the three sweeps in one pool of worker processes, each
# sweep into its own dir of one output dir (docs/sweeps.md), and builds the report. Each of them
# includes this file, so e.g. `sphere-track run -m experiment=table1`.
progress: false
seed: 0
