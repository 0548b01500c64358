import pytest


@pytest.fixture
def nan_gain_override() -> str:
    """A bottom-controller gain set to NaN on the command line."""
    return "controller.hsmc.k=nan"
