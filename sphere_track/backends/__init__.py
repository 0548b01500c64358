"""Backends: where torques go and observations come from (simulation now, the robot later)."""

from sphere_track.backends.sim import SimBackend, make_backend

__all__ = ["SimBackend", "make_backend"]
