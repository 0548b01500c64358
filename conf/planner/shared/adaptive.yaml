# RBFNN and adaptive-law settings shared by AN-MPC (small, large) and VAN-MPC; they differ only
# in step_size. Values the paper does not give were chosen once and tuned ONLY on the flat floor,
# sine trajectory, Δu = [0.2 v, 0] (dv02): first on a kinematic stand-in, then (b) on the full
# Euler–Lagrange loop with HSMC/HTSMC, judged by the mean d_m of the three adaptive planners; then left alone.
adaptive:
  m: 5               # 2m+1 = 11 centres per sub-network: ζ resolves the uncompensated level in steps of 0.2
  o0: 0.5            # O_0: distance and speed residuals weigh equally in the velocity sub-network
  o1: 0.5            # O_1: heading and roll residuals weigh equally in the roll sub-network
  b: 0.3             # width b_j (all j): sets Σh², so the learning speed; on the EL loop b = 0.8 let Γ = 1.5 wind Δv̂ up while the torque-limited start lags the command (VAN-MPC d_m 6 m), b = 0.3-0.4 is stable for all three
  gamma: 0.8         # E_c = γE_e + (1−γ)E_r: mostly model error (learns Δu), some tracking error (speeds it up); 0.7/0.9 within a few %
  K: [1.0, 1.0, 1.0] # CLF decay rate (eq. 27): ½E_cᵀKE_c is ~1e-3 at cm errors, so the CLF rarely binds hard
  norm_floor: [0.01, 0.05, 0.01, 0.02]  # MaxAbs floor [m, m/s, rad, rad]: residuals below sensor noise stay < 1
  W_clip: 10.0       # |Ŵ| bound: Γ·Σh·W_clip ≫ any plausible Δu, only catches a runaway/non-finite state
  buffer_length: 10  # l: ζ̄ averages the last 1 s of levels, long enough to break Γ's gradient path
  clf: true          # 16g on (set false for the ablation)
  clf_slack_weight: 100.0  # linear penalty on the CLF slack: dominates the cost at cm-level violations
  # Departures from the paper where it is open or misbehaves (docs/model-and-choices.md, "Robust
  # adaptation"); planner=vanmpc_paper / anmpc_*_paper, or planner.adaptive.robust.enabled=false,
  # is the paper-exact planner. The ablation (docs/reproduction.md) turns each one on alone.
  robust:
    enabled: true                  # master switch: false turns every option below off
    project_du: true               # Δû projected onto [physical_u_min − u_min, physical_u_max − u_max] (the commands 16d allows stay physical), with anti-windup of Ŵ
    clip_command: true             # the command sent is kept within the physical limits below, as well as 16d's shifted box
    normaliser_window_s: 0.0       # > 0: χ's MaxAbs (eq. 23) over the last that many s; 0 = over the whole run (the paper's reading). Off: on flat/sine/dv02 a 2.5-10 s window gains <= 4 % mean d_m but VAN-MPC's e_rmser goes 0.30 -> 0.48-0.80 (docs/model-and-choices.md)
    physical_u_min: [0.0, -0.45]   # the robot's command limits: no reversing; ~0.45 rad, the lean HTSMC can reach inside the roll joint's ±0.5236 rad (conf/controller/smc.yaml, beta_margin)
    physical_u_max: [1.2, 0.45]    # 1.2 m/s = the main joint's ±3 rad/s action limit × R 0.4 m (shared/reference/robot-platform.md)
