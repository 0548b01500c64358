# Simulated backend: the Euler–Lagrange sphere integrated by SciPy over each 20 ms control interval.
name: sim
method: RK45      # scipy.integrate.solve_ivp method; explicit RK is enough: the model is not stiff at 50 Hz
rtol: 1.0e-6      # relative tolerance (default accuracy; tests of energy use tighter ones)
atol: 1.0e-8      # absolute tolerance on angles (rad) and rates (rad/s)
compiled: true    # the RHS as compiled C, cached on disk (sphere_track/compiled.py); false: CasADi's interpreter, same function
