"""The exit codes of `sphere-track` (README, "Exit codes"), in one place."""

EXIT_FAILED = 1  # a run failed (a bug or a numerical failure: see run.log)
EXIT_BAD_INPUT = 2  # unknown group option or key, wrong type or value
EXIT_LINK_LOST = 3  # the robot link was lost
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM
