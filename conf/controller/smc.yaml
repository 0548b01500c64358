# Bottom controllers (paper eq. 4): HSMC for the velocity, HTSMC for the roll/direction, at 50 Hz.
# Gains tuned on the flat nominal plant (conf/robot/rotunbot.yaml) with the full 4-DOF model, 20 ms
# torque hold, torque limits of the robot group; the sliding-surface conditions are in the
# HSMC / HTSMC docstrings and checked by make_bottom_controllers.
name: smc
dt_s: 0.02                # 50 Hz bottom-controller rate (paper, Section II.A)
compiled: true            # both laws and the affine form as one compiled C function, cached on disk; false: CasADi's interpreter
hsmc:
  lambda_v: 5.0           # velocity-surface weight: with g_v ~ 5.7 m/s^2/rad, omega_n ~ 5.3 rad/s; tuned on flat for a 5% step settle in ~1.45 s (0 -> 0.5 m/s, torque-limited)
  c_alpha: 8.0            # pendulum-pitch surface slope: damping 2*zeta*omega_n of the sliding motion (zeta ~ 0.75); tuned with lambda_v
  k: 10.0                 # linear reaching gain (1/s): k*dt = 0.2 keeps the sampled reaching law well inside its stability bound
  eta: 0.3                # switching gain (rad/s^2): above the roll-torque coupling |b_alpha,r| tau_r_max seen on the 4-DOF model
  boundary_layer: 0.2     # phi (rad/s) of sat(S/phi): removes chattering at 50 Hz; inside it the law is linear
  error_limit: 0.15       # e_max (m/s): clip on the velocity error so a step asks alpha ~ lambda_v*e_max/c_alpha ~ 0.09 rad, within tau_v_max
htsmc:
  c_r: 1.0                # lean-error surface slope (1/s); must be < c_beta (Hurwitz condition of the sliding motion)
  c_beta: 12.0            # roll-joint surface slope (1/s); with c_r and mu puts the dominant lean poles near -3.7 +- 3.8j
  mu: 4.0                 # lean-surface weight in the second layer; 0 < mu < b_beta/b_r ~ 7 so the control gain stays away from 0; tuned on flat for a 5% lean settle in ~0.9 s (q_rd = 0.15 rad)
  k1: 10.0                # linear reaching gain (1/s), k1*dt = 0.2 as for the HSMC
  k2: 1.0                 # fast-terminal reaching gain: above the drive-torque coupling on the lateral rows
  rho: 0.5                # terminal exponent, 0 < rho < 1 (finite-time reach)
  boundary_layer: 0.1     # phi of sat(S/phi) (rad/s) against chattering
  beta_margin: 0.07       # the beta reference (and so the reachable lean, ~0.45 rad) stays 0.07 rad inside the +-0.5236 rad roll-joint limit: room for the ~12% transient beta overshoot of a full-range lean step
