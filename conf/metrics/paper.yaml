# Parameters of the indicators of Section IV.A (metrics.py defines each one precisely).
name: paper
rise_threshold_m: 0.2        # t_r: first time the distance falls below 0.2 m (paper, Section IV.A)
peak_prominence_m: 0.05      # d_fp: first local maximum standing at least 5 cm above its surroundings (our choice: ignores sensor-scale ripples)
fluctuation_window_s: 1.0    # e_rmsv, e_rmsq: RMS deviation from the 1 s centred moving mean (our reading of "error boundaries")
relative_error_min_truth: 1.0e-3  # relative error only where |true Δu| exceeds this (avoids 0/0 when the command is zero)
