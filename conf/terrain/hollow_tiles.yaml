# Ground with hollow tiles (Fig. 11c): paving with hollows (open cells / loose, hollow-backed tiles).
# Large uncertainty (Table II: MPC never gets below 0.2 m). Values and their checks: docs/terrains.md.
name: hollow_tiles
grade_x: 0.0                  # level site
grade_y: 0.0
disturbance_corr_time_s: 0.5  # as rubber: roughness ~0.25 m met at 0.5 m/s (chosen)
rolling_coulomb: 0.02         # Engineering ToolBox rolling coefficients: 0.01-0.015 car tyre on small new cobbles, 0.03 on large worn cobbles; uneven hollow paving taken between
rolling_viscous: 0.008        # s/m: losses over joints grow with speed (chosen, same form as rubber, doubled)
smoothing_speed_mps: 0.02     # numerical sign smoothing, as rubber
slip_base: 0.0                # hard surface: no creep
slip_per_traction: 0.15       # firm ground, as rubber (Brixius initial slope)
slip_max: 0.5
lateral_creep: 0.0
disturbance_std_nm: 3.0       # N m: rocking tiles and hollow lips, ~0.5% of m g R (chosen)
tile_size_m: 0.5              # common 500 mm x 500 mm outdoor paving slab
depression_depth_m: 0.0052    # calibrated (docs/calibration/); was 0.006: the 0.4 m shell sags w^2/(8R) into a hollow of width w: 0.2 m hollows give 12.5 mm, taken at half (partly filled)
edge_speed_loss: 0.043        # calibrated (docs/calibration/); was 0.03: speed fraction lost per joint: impact about a lip h, m R h / M_thth, for h ~ 13 mm (raised lip of a loose tile)
edge_width_m: 0.03            # m: loss window either side of a joint (~ contact patch half-length of a rigid shell)
