"""The `sphere-track` console script: the CLI imported, then run.

Importing the CLI (Typer, Hydra's config module, OmegaConf) takes ~0.15 s before any command
handles Ctrl-C: one pressed in that window (a typo seen just after Enter) printed a
KeyboardInterrupt traceback from the import. Here it ends the command as an interrupt does once
the command runs: no traceback, exit 130.
"""

from __future__ import annotations

import sys

from sphere_track.cli.exit_codes import EXIT_INTERRUPTED


def main() -> None:
    try:
        from sphere_track.cli.main import main as run
    except KeyboardInterrupt:
        sys.exit(EXIT_INTERRUPTED)
    run()
