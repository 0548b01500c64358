"""Whether an address stays on this machine (the robot link's default, and the line past which an
unauthenticated link is refused)."""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``. Any other name counts as off loopback: deciding
    by a DNS lookup at validation would trust whatever the resolver says today."""
    if host.lower() in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def unauthenticated_off_loopback(hosts: Mapping[str, str], key_file: str | None, insecure: bool) -> list[str]:
    """``name=value`` of each of ``hosts`` (how the user spells the key or option → the address)
    that leaves loopback on a link without a pre-shared key and not knowingly ``insecure``: the
    link's one rule, for both ends (sphere_track.schema.backend.Robot, .bridge.Bridge). Empty:
    the link may run."""
    if key_file is not None or insecure:
        return []
    return [f"{name}={host}" for name, host in hosts.items() if not is_loopback(host)]
