"""Imported when used: the command modules of `sphere-track` and its rich consoles.

Every command pays for what the CLI imports before it runs; `sphere-track config` needs neither
the other commands' modules (each imports rich's progress bars, tables, …) nor rich itself. So the
top-level group knows the other commands by name and imports a command's module the first time
that command is asked for (to run it, or to list it in `--help`), as click's lazily loaded
groups do.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, MutableMapping

import typer
from typer.core import TyperGroup


class LazyConsole:
    """A rich Console built on first use."""

    def __init__(self, **kwargs) -> None:
        self._kwargs = kwargs
        self._console = None

    def get(self):
        """The Console itself (for APIs that want one, e.g. rich.live)."""
        if self._console is None:
            from rich.console import Console

            self._console = Console(**self._kwargs)
        return self._console

    def __getattr__(self, name: str):
        return getattr(self.get(), name)


class _Commands(MutableMapping):
    """A group's click commands by name; those of a lazy module are made from it on first access
    (the module's ``register(app)`` run on a Typer of its own, converted as Typer converts any)."""

    def __init__(self, loaded: MutableMapping, lazy: dict[str, str], owner: typer.Typer) -> None:
        self._loaded = loaded
        self._lazy = {name: module for name, module in lazy.items() if name not in loaded}
        self._owner = owner

    def _load(self, module: str) -> None:
        from typer.main import get_command_from_info

        sub = typer.Typer()
        importlib.import_module(module).register(sub)
        for info in sub.registered_commands:
            cmd = get_command_from_info(info, pretty_exceptions_short=self._owner.pretty_exceptions_short,
                                        rich_markup_mode=self._owner.rich_markup_mode)
            self._loaded[cmd.name] = cmd
        self._lazy = {n: m for n, m in self._lazy.items() if m != module}

    def __getitem__(self, name: str):
        if name not in self._loaded and name in self._lazy:
            self._load(self._lazy[name])
        return self._loaded[name]

    def __setitem__(self, name: str, cmd) -> None:
        self._loaded[name] = cmd

    def __delitem__(self, name: str) -> None:
        del self._loaded[name]

    def __iter__(self) -> Iterator[str]:
        yield from self._loaded
        yield from (n for n in self._lazy if n not in self._loaded)

    def __len__(self) -> int:
        return len(set(self._loaded) | set(self._lazy))


def lazy_group(app: typer.Typer, commands: dict[str, str]) -> type[TyperGroup]:
    """A TyperGroup class (``typer.Typer(cls=...)``) that adds ``commands`` ({command name: module
    whose ``register(app)`` defines it}) to ``app``'s own, importing each module when needed."""

    class LazyGroup(TyperGroup):
        def __init__(self, **kwargs) -> None:
            super().__init__(**kwargs)
            self.commands = _Commands(self.commands, commands, app)

        def list_commands(self, ctx) -> list[str]:
            return list(self.commands)

    return LazyGroup
