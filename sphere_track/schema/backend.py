"""The backend group (conf/backend): the simulated sphere or the robot link, told apart by ``name``."""

from __future__ import annotations

from typing import Annotated, Literal, Optional, Union

from pydantic import Discriminator, Tag, model_validator

from sphere_track.schema.component import UserBackend, tag_by
from sphere_track.schema.types import Name, Port, PortOrAny, Positive, PositiveInt, Schema


class Sim(Schema):
    name: Literal["sim"]
    method: Literal["RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA"] = "RK45"
    rtol: Positive = 1e-6
    atol: Positive = 1e-8
    compiled: bool = True


class Robot(Schema):
    """docs/robot-protocol.md: where this end listens, where the bridge is, the watchdog."""

    name: Literal["robot"]
    host: Name = "127.0.0.1"
    port: PortOrAny = 47210  # where this end listens
    bridge_host: Name = "127.0.0.1"
    bridge_port: Port = 47211
    link_timeout_ms: Positive = 100.0
    connect_timeout_ms: Positive = 3000.0
    hello_interval_ms: Positive = 50.0
    stop_repeat: PositiveInt = 10
    stop_interval_ms: Positive = 10.0
    key_file: Optional[Name] = None  # pre-shared key (protocol v2); only the path is ever kept
    insecure: bool = False  # allow protocol v1 (unauthenticated) off loopback

    @model_validator(mode="after")
    def _authenticated_off_loopback(self):
        from sphere_track.backends.loopback import unauthenticated_off_loopback

        off = unauthenticated_off_loopback({"host": self.host, "bridge_host": self.bridge_host}, self.key_file, self.insecure)
        if off:
            raise ValueError(
                f"{' and backend.'.join(off)} {'leave' if len(off) > 1 else 'leaves'} loopback, and an unauthenticated link lets anyone on that "
                "network drive the robot: set backend.key_file (sphere-track robot-keygen --out FILE) or, "
                "knowingly, backend.insecure=true")
        return self

    @model_validator(mode="after")
    def _key_file_usable(self):
        if self.key_file is not None:
            from sphere_track.backends.keyfile import KeyFileError, load_key

            try:
                load_key(self.key_file)  # owner-only, a key of the right size; its content is never shown
            except KeyFileError as exc:
                raise ValueError(f"key_file: {exc}") from None
        return self


Backend = Annotated[
    Union[Annotated[Sim, Tag("sim")], Annotated[Robot, Tag("robot")], Annotated[UserBackend, Tag("user")]],
    Discriminator(tag_by("name")),
]
