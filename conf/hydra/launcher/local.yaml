# Submitit's local mode (submitit_local): the same job mechanics as on SLURM — the task function is
# pickled, each run a separate process, results collected by the parent — on this machine. Use it
# to try a cluster sweep before submitting it:  sphere-track run -m hydra/launcher=local planner=mpc,vanmpc
defaults:
  - submitit_local

timeout_min: 20          # per-run wall limit in minutes (the job is killed past it and counted as failed)
cpus_per_task: 1         # a run is single-threaded
gpus_per_node: 0         # no GPU is used
