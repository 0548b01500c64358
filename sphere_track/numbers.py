"""What counts as a number in data read back (a metrics.json value, a logged column, a YAML
config): an int or a float, never a bool, though Python's bool is an int."""

from __future__ import annotations


def is_number(value) -> bool:
    """True for an int or float (numpy's float64 included, a float subclass), False for a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)
