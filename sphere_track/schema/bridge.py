"""`sphere-track robot-emulator`'s own options: the bridge's end of the robot link and the faults it
injects (the run config it simulates is checked by :class:`sphere_track.schema.run.RunConfig`).

The keys are the options as the user types them (``--hold-ms``), so an error names the option;
every option of the command is a field here (one without a field is refused as an unknown key,
so a new option cannot go unchecked).
The two ends mirror each other: the bridge binds ``--bridge-port`` (0: any free port) and sends to
``--port``, where the robot backend (backend.port) listens.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Optional

from pydantic import ConfigDict, ValidationError, model_validator

from sphere_track.schema.types import Fraction, Name, NonNegative, Port, PortOrAny, Positive, Schema


def option(name: str) -> str:
    """The command-line spelling of a parameter: ``hold_ms`` → ``--hold-ms``."""
    return "--" + name.replace("_", "-")


class Bridge(Schema):
    model_config = ConfigDict(alias_generator=option)

    host: Name  # the robot backend's address: state frames go there
    port: Port
    bridge_host: Name  # the address the bridge binds
    bridge_port: PortOrAny
    loss: Fraction  # a datagram lost every time (1) is no link
    delay_ms: NonNegative
    jitter_ms: NonNegative
    freeze_after: Optional[NonNegative] = None  # seconds into a session
    crash_after: Optional[NonNegative] = None
    hold_ms: Positive  # a zero hold zeroes every torque on arrival
    duration: Optional[NonNegative] = None
    key_file: Optional[Name] = None  # read (and refused if unusable) by the command itself
    insecure: bool = False

    @model_validator(mode="after")
    def _authenticated_off_loopback(self):
        from sphere_track.backends.loopback import unauthenticated_off_loopback

        off = unauthenticated_off_loopback({"--host": self.host, "--bridge-host": self.bridge_host},
                                           self.key_file, self.insecure)
        if off:
            raise ValueError(f"{' and '.join(off)} {'leave' if len(off) > 1 else 'leaves'} loopback, and an unauthenticated bridge obeys anyone "
                             "on that network: give --key-file FILE (sphere-track robot-keygen) or, knowingly, --insecure")
        return self

    @classmethod
    def from_options(cls, params: Mapping) -> "Bridge":
        """The command's options (click's ``ctx.params``, by parameter name) checked, or
        :class:`~sphere_track.schema.errors.ConfigError` with one line naming the option."""
        from sphere_track.schema.errors import ConfigError, one_line

        try:
            return cls.model_validate({option(k): v for k, v in params.items()})
        except ValidationError as exc:
            raise ConfigError(one_line(exc)) from None
