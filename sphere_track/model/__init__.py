"""Nominal models: kinematics f̂ (eq. 2, 17) and the Euler–Lagrange dynamics (eq. 3).

Equation numbers are the paper source's labels (the mapping to the printed ones: planners/__init__.py)."""
