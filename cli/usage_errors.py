"""A mistake on the command line Typer itself catches is one line, as our own errors are.

Typer reports the usage errors of its parser (an option it does not know, a missing argument,
a value outside an option's range such as ``--jobs 0``) as a usage line, a hint line and a
boxed panel that rich folds to the terminal's width: five lines to say one thing, unlike every
other bad input of this CLI (``error: ...``, exit 2). ``one_line_usage_errors(cls)`` gives a
command group class whose standalone ``main`` prints them as ``error: <Typer's message> (see
`sphere-track CMD --help`)`` on stderr and exits with the error's own code (2 for a usage
error). Everything else is Typer's own: help pages, completion, ``typer.Exit`` codes, Ctrl-C
(130) and an aborted prompt (``Aborted!``, 1).
"""

from __future__ import annotations

import sys

from typer import _click
from typer.core import TyperGroup
from typer.exceptions import Abort


def one_line(exc: _click.ClickException) -> str:
    """Typer's message for ``exc`` on one line, with where to read the command's options."""
    text = " ".join(exc.format_message().split())
    ctx = getattr(exc, "ctx", None)
    if ctx is not None:
        text += f" (see `{ctx.command_path} --help`)"
    return text


def one_line_usage_errors(group: type[TyperGroup]) -> type[TyperGroup]:
    class OneLineUsageErrors(group):  # type: ignore[misc, valid-type]
        def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
            if not standalone_mode:  # the caller handles exceptions itself
                return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
            try:
                rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
            except _click.exceptions.NoArgsIsHelpError as exc:
                sys.exit(exc.exit_code)  # the help page is printed already (Typer prints nothing more)
            except _click.exceptions.ClickException as exc:
                from rich.console import Console

                Console(stderr=True).print(f"[bold red]error:[/] {one_line(exc)}", markup=True,
                                           highlight=False, soft_wrap=True)
                sys.exit(exc.exit_code)
            except Abort:
                print("Aborted!", file=sys.stderr)
                sys.exit(1)
            # not standalone, Typer returns an explicit typer.Exit's code, else the command's value
            sys.exit(rv if isinstance(rv, int) and not isinstance(rv, bool) else 0)

    return OneLineUsageErrors
