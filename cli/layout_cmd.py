"""`sphere-track layout`: write the shipped Foxglove layout to a file, to import in Foxglove."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

err = Console(stderr=True, soft_wrap=True, highlight=False)
out = Console(soft_wrap=True, highlight=False)

from sphere_track.cli.exit_codes import EXIT_BAD_INPUT  # noqa: E402


def layout(
    out_file: Path = typer.Option(Path("sphere-track-layout.json"), "--out", "-o",
                                  help="Where to write the layout JSON."),
) -> None:
    """Write the Foxglove layout (3D view of robot, path and horizon; plots of distance, v, Δv̂, Γ,
    solve time). In Foxglove: Layouts menu → Import from file…, then open a run.mcap or
    connect to a live run (ws://127.0.0.1:8765)."""
    from sphere_track.log.layout import layout_text

    try:
        if out_file.is_dir():
            raise IsADirectoryError(21, "is a directory")
        out_file.parent.mkdir(parents=True, exist_ok=True)
        out_file.write_text(layout_text(), encoding="utf-8")
    except OSError as exc:
        err.print(f"[bold red]error:[/] cannot write {out_file}: {exc.strerror or exc}")
        raise typer.Exit(EXIT_BAD_INPUT)
    out.print(f"layout: {out_file} (Foxglove: Layouts → Import from file…)")


def register(app: typer.Typer) -> None:
    app.command(name="layout", help=layout.__doc__)(layout)
