"""`sphere-track bench`: planner step times, the do-mpc peer, and the closed loop's real-time factor."""
