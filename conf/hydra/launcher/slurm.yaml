# SLURM cluster launcher (hydra-submitit-launcher's submitit_slurm): one array job per sweep, one
# array task per run, each a process of its own (no CasADi object crosses a process boundary; every
# task builds its own NLP). Values here are an example; override any of them on the command line:
#   sphere-track run -m hydra/launcher=slurm hydra.launcher.partition=cpu 'seed=range(0,10)' planner=mpc,vanmpc
# Every key of submitit_slurm is available (qos, account, mem_gb, constraint, setup, ...).
defaults:
  - submitit_slurm

partition: null          # the queue to submit to (sinfo lists them); null = the cluster's default partition
timeout_min: 20          # per-run wall limit in minutes; a full 37.7 s sine run takes ~4-10 s, Gerono ~3x that
cpus_per_task: 1         # a run is single-threaded (IPOPT + SciPy); more CPUs per task only wait
mem_gb: 2                # per task; a run needs a few hundred MB
array_parallelism: 64    # at most this many runs of the sweep at once (be kind to the queue)
tasks_per_node: 1        # one run per array task
nodes: 1
# Submitit's pickles and each task's stdout/stderr; failed tasks leave their error here as well.
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
