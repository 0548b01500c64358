"""Nominal models: kinematics f̂ (eq. 2, 17) and the Euler–Lagrange dynamics (eq. 3)."""
