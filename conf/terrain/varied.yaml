# Varied terrain (Fig. 11e, Section IV.C): rubber ground on the right (X >= 0), grass on the left.
# The Gerono reference (eq. 36, X = 8 sin(t/16)) starts at the origin heading +X, runs its right lobe
# on rubber, crosses X = 0 at t = 16*pi and runs its left lobe on grass: "from rubber ground which
# locates on the right to the grass". Surface values repeat rubber.yaml and grass.yaml (a test keeps
# them equal); the map is a config value: half-planes normal . (X, Y) >= offset, first match wins.
name: varied
grade_x: 0.0                  # level site
grade_y: 0.0
disturbance_corr_time_s: 0.5  # as rubber and grass (chosen)
blend_width_m: 0.1            # m: the plant blends the two surfaces over ~0.1 m either side of the boundary (a turf edge)
regions:
  - {surface: rubber, normal: [1.0, 0.0], offset: 0.0}   # X >= 0: rubber, on the right
  - {surface: grass}                                    # everywhere else: grass
surfaces:
  rubber:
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
  grass:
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
