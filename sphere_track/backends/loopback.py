"""Whether an address stays on this machine (the robot link's default, and the line past which an
unauthenticated link is refused)."""

from __future__ import annotations

import ipaddress


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``. Any other name counts as off loopback: deciding
    by a DNS lookup at validation would trust whatever the resolver says today."""
    if host.lower() in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
