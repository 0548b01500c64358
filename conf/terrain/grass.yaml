# Grass (Fig. 11d): turf on soil. Large uncertainty, much of it kinematic (slip, creep: Delta-delta of
# eq. 14) so it never shows in R*theta_dot. Values and their checks: docs/terrains.md.
name: grass
grade_x: 0.0                  # level lawn
grade_y: 0.0
disturbance_corr_time_s: 0.5  # as rubber (chosen)
rolling_coulomb: 0.022        # Engineering ToolBox: 0.04-0.08 car tyre on soil medium hard; c_rr ~ sqrt(sinkage/D), so the 0.8 m shell on mown turf at about half
rolling_viscous: 0.01         # s/m: turf drag grows with speed (chosen)
smoothing_speed_mps: 0.02     # numerical sign smoothing
slip_base: 0.0                # calibrated (docs/calibration/); was 0.12: realised speed below R*theta_dot at zero traction: blades bend and the shell rolls on a shorter effective radius (sinkage creep, chosen)
slip_per_traction: 0.25       # ds/d(F/N) on soft turf: Brixius traction curve with a low mobility number Bn ~ 10: 1/(0.88*(1-e^-1)*7.5) ~ 0.24
slip_max: 0.5                 # saturation
lateral_creep: 0.169          # calibrated (docs/calibration/); was 0.3: side creep speed per v*tan(q_r): a leaning shell shears the turf outward of the turn (chosen, like a tyre's slip angle ~0.3 rad per unit lateral load)
disturbance_std_nm: 2.0       # N m: tufts and soil unevenness (chosen)
tile_size_m: null             # no tiles
depression_depth_m: 0.0
edge_speed_loss: 0.0
edge_width_m: 0.03            # unused without tiles
