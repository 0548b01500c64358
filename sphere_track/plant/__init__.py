"""The simulated plant: SciPy integration of the Euler–Lagrange sphere (eq. 2, eq. 3)."""

from sphere_track.plant.plant import GeneralizedForce, PlantState, SpherePlant, rhs_function

__all__ = ["GeneralizedForce", "PlantState", "SpherePlant", "rhs_function"]
