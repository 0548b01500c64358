# Pure pursuit (not in the paper): a classic geometric tracker as a baseline, built through the
# public extension point (_target_) only, on the same 10 Hz command and bottom controllers.
# docs/tutorial-own-planner.md walks through it. None of its values was tuned on a result.
_target_: sphere_track.baselines.pure_pursuit.PurePursuit
name: pure_pursuit
dt_s: 0.1          # the planners' 10 Hz (paper, Section IV)
lookahead_s: 1.5   # as far ahead as the MPC's horizon sees (15 x 0.1 s): the same preview for both
speed_gain: 1.0    # 1/s: a 0.2 m lag asks 0.2 m/s above v_ref (one time constant of 1 s, the lean's)
v_max: 0.697       # the shared MPC box (conf/planner/shared/mpc.yaml u_max, calibrated): the same robot limits
q_max: 0.35
horizon: 15        # poses predicted for the log (by eq. 2), as many as the MPC's
