"""Identification of the simulated world from the paper's baseline (MPC) rows only.

``spec``        what is fitted (parameters, their bounds and config paths) against which cells;
``objective``   the documented residual of one cell and of a stage (pure);
``driver``      runs a stage's cells over seeds on a process pool and drives scipy.optimize;
``provenance``  writes the calibrated values with their provenance, and into conf/;
``report``      the calibration report: a table and a figure of ours against the paper's.

The adaptive planners' rows never enter: they are the predictions the study tests.
"""
