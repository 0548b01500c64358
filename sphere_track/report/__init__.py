"""The paper's tables and figures, rebuilt from run logs (MCAP) alone.

``collect`` finds and reads runs, ``series`` turns one run's log into the aligned series the
indicators need, ``tables``/``figures`` render, ``document`` ties them into report.md/.html, and
``published`` holds the paper's own numbers (Tables I and II) for comparison.  ``cell_settings``
says where the runs a cell averages, or the planners a condition compares, differ in more than
the seed and the planner.
"""
