# Settings every planner shares (MPC, AN-MPC, VAN-MPC, oracle), pulled in with
# `defaults: [shared/mpc@_here_, _self_]`, so the planners compared differ only in Δû.
dt_s: 0.1            # the paper's planner rate, 10 Hz (Section IV)
horizon: 15          # N: 1.5 s look-ahead ≈ 1 m of path at the sine's 0.5–0.7 m/s, enough to turn onto the path
substeps: 2          # RK4 steps per 0.1 s interval: error << 1 mm at φ̇ ≤ 0.6 rad/s, keeps the NLP small
Q: [10.0, 10.0, 5.0] # position error dominates (the paper scores distance); heading weight 5 steers the approach. Tuned on the EL loop, flat/sine/dv02, with R
R: [10.0, 50.0]      # input tracking about u_ref: the lean weight keeps commanded leans within what HTSMC realises (0.3 rad takes ~1 s on the 13.5 N m roll axle); R = [1, 1] limit-cycles on the EL plant. Tuned on flat/sine/dv02 over R_v in {5,10,20} x R_q in {30,50,100}, MPC d_m 0.18-0.33 there
x_min: [-100.0, -100.0, -.inf]  # 16c: an arena bound far outside every trajectory; φ continuous, unbounded
x_max: [100.0, 100.0, .inf]
u_min: [0.0, -0.35]  # 16d on the effective input: no reversing; lean limited below the 0.5236 rad roll joint limit
u_max: [0.697, 0.35]  # calibrated (docs/calibration/); was [1.0, 0.35]: 1.0 m/s: robot top speed with margin above the sine's 0.71 m/s peak reference speed
solver:
  name: sqpmethod    # nlpsol plugin: sqpmethod (SQP over a dense QP, qrqp) or ipopt (the paper's); same closed-loop indicators to 3e-6 m (docs/bench.md)
  qpsol: qrqp        # sqpmethod's QP solver: qrqp (active set) or osqp
  compiled: true     # sqpmethod only: the whole solver generated as C, compiled once and cached on disk (sphere_track/compiled.py); false: CasADi's interpreter, same iterates
  rti: false         # sqpmethod only: true = one SQP iteration per sample (real-time iteration), an option; its accuracy against the full solve is in docs/bench.md
  jit: false         # compile the NLP's derivatives with gcc at build time (interpreted solver only)
  max_iter: 100      # iterations; warm-started solves need < 20, the cap bounds a bad step's time
  tol: 1.0e-6        # tolerance (IPOPT tol; SQP primal and dual): far below the mm-level effect on the command
