# SLURM cluster launcher (hydra-submitit-launcher's submitit_slurm): one array job per sweep, one
# array task per run, each a process of its own (no CasADi object crosses a process boundary; every
# task builds its own NLP).  The parent process submits, shows pending/running/done as the cluster
# counts them (squeue, sacct), and collects the results; the jobs write only into their own run
# dirs under hydra.sweep.dir, which must be on a filesystem the compute nodes share with the
# submitting machine (your home or project space; not /tmp).
#   sphere-track run -m hydra/launcher=slurm hydra.launcher.partition=cpu 'seed=range(0,10)' planner=mpc,vanmpc
#   sphere-track paper --launcher slurm hydra.launcher.partition=cpu hydra.launcher.account=my_project
# The defaults below run as they are on the single-node cluster of scripts/slurm-local.  Keys a
# cluster user typically sets are marked (*); every key of submitit_slurm is available (qos,
# constraint, exclude, mem_per_cpu, setup, additional_parameters, ...).
defaults:
  - submitit_slurm

partition: null          # (*) the queue to submit to (sinfo lists them); null = the cluster's default partition
account: null            # (*) the account jobs are charged to, where the cluster requires one (sacctmgr show assoc user=$USER)
qos: null                # (*) quality of service, where the cluster has several
timeout_min: 20          # (*) per-run wall limit in minutes; a full 37.7 s sine run takes ~4-10 s, Gerono ~3x that
cpus_per_task: 1         # a run is single-threaded (IPOPT + SciPy); more CPUs per task only wait
mem_gb: 2                # (*) per task; a run needs a few hundred MB
array_parallelism: 64    # (*) at most this many runs of the sweep at once (be kind to the queue)
tasks_per_node: 1        # one run per array task
nodes: 1
name: sphere-track       # the job name squeue and sacct show (submitit's default would be Hydra's "main")
# (*) shell lines run in each job before the run, e.g. ["module load python/3.11", "source ~/venvs/st/bin/activate"]
# on clusters whose nodes do not see the submitting shell's environment (SLURM passes it on by default).
setup: null
# Submitit's pickles and each task's stdout/stderr; failed tasks leave their error here as well.
# Keep it a folder of job-id subdirs (".../%j"): the progress line finds the sweep's jobs there.
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
