# Rubber ground (Fig. 11b): resilient rubber flooring. Small uncertainty: plain MPC still converges
# (Table II, rubber). Coefficients are on top of the nominal model's own losses (robot group:
# rolling_damping ~ c_rr 0.005 at 0.5 m/s, the tiled floor). See docs/terrains.md.
name: rubber
grade_x: 0.0                  # level floor (rise over run along X)
grade_y: 0.0                  # level floor (along Y)
disturbance_corr_time_s: 0.5  # roughness length ~0.25 m met at 0.5 m/s: corner 1/(2*pi*0.5) ~ 0.3 Hz (chosen)
rolling_coulomb: 0.0043       # calibrated (docs/calibration/); was 0.008: c_rr added by a soft floor: Hoffman et al. 2003 (Am J Phys Med Rehabil 82:880) carpet adds 0.0118 over linoleum; resilient rubber taken at ~2/3 of that
rolling_viscous: 0.004        # s/m: c_rr grows with speed (Hoffman 2003: "velocity dependent"); +0.002 at 0.5 m/s (chosen)
smoothing_speed_mps: 0.02     # m/s width of tanh(v/eps) replacing sign(v): well below operating speeds (numerical)
slip_base: 0.0                # rubber grips: no creep at zero traction
slip_per_traction: 0.154      # calibrated (docs/calibration/); was 0.15: ds/d(F/N) on firm ground: inverse of the initial slope 0.88*7.5 of Brixius' traction curve (ASAE 87-1622), ~6.6
slip_max: 0.5                 # saturation of the slip ratio (full spin is never reached at these loads)
lateral_creep: 0.0            # no side creep on a grippy floor
disturbance_std_nm: 0.5       # N m: std of the band-limited roughness torque, ~1e-3 of m g R (chosen: near-smooth floor)
tile_size_m: null             # rubber rolls seamlessly: no tile pattern
depression_depth_m: 0.0       # no depressions
edge_speed_loss: 0.0          # no edges
edge_width_m: 0.03            # unused without tiles (kept so every key is explicit)
