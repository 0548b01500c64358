# Log records of a run go to <run dir>/run.log; the console shows only warnings and the progress bar.
version: 1
formatters:
  simple:
    format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stderr
    level: WARNING
  file:
    class: logging.FileHandler
    formatter: simple
    filename: ${hydra.runtime.output_dir}/run.log
  job_stderr:
    class: logging.StreamHandler
    formatter: simple
    stream: ext://sys.stderr
    level: INFO
root:
  level: INFO
  handlers: [console, file]
loggers:
  # submitit (the SLURM and local cluster launchers) logs its bookkeeping after the run returns; it
  # goes to the job's stderr file under .submitit/<job id>/, not into run.log, so that a run skipped
  # by --resume leaves its run.log as the run wrote it.
  submitit:
    level: INFO
    handlers: [job_stderr]
    propagate: false
disable_existing_loggers: false
