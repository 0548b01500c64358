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
root:
  level: INFO
  handlers: [console, file]
disable_existing_loggers: false
