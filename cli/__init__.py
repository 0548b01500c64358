"""The `sphere-track` command line (Typer front, Hydra configs)."""
