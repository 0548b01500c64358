"""sphere-track: multi-terrain trajectory tracking for pendulum-driven spherical robots."""

__version__ = "0.1.0"
