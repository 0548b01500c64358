"""An option the command line does not give costs nothing to parse.

Typer (0.2x) coerces each option's value through a pydantic TypeAdapter that it builds the first
time the option is processed, even when the value is None (an option not given, e.g. `--help`
or the `--install-completion` / `--show-completion` flags Typer adds to every app), although for
None its coercion returns None (or () for a multi-value option) before the adapter is used. So
every `sphere-track` process imported pydantic and built adapters (~0.15 s, a fifth of a short
run's start) for options nobody gave. ``install()`` makes a None go through the same None branch
without building the adapter: the value, the required check and the callback are Typer's own.
A Typer whose internals differ is left as it is (the start is slower, nothing else changes).
"""

from __future__ import annotations

_installed = False


def install() -> None:
    """Patch Typer's parameter class once (idempotent; a no-op on a Typer without these internals)."""
    global _installed
    if _installed:
        return
    _installed = True
    try:
        from typer._coercion import PassThroughRuntimeParam
        from typer.core import _TyperParameter
    except ImportError:
        return
    process_value = getattr(_TyperParameter, "process_value", None)
    if process_value is None or not hasattr(_TyperParameter, "get_runtime_param"):
        return

    def process_unset_cheaply(self, ctx, value):
        if value is not None or getattr(self, "_runtime_param", True) is not None:
            return process_value(self, ctx, value)
        desc = self.type_descriptor
        # RuntimeParam.coerce answers None before it calls the subclass (the adapter): any
        # subclass gives the same answer; the pass-through one needs no pydantic
        self._runtime_param = PassThroughRuntimeParam(annotation=desc.annotation, parameter_info=desc.parameter_info)
        try:
            return process_value(self, ctx, value)
        finally:
            self._runtime_param = None  # a later non-None value builds Typer's own coercion

    _TyperParameter.process_value = process_unset_cheaply
