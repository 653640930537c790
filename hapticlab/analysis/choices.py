"""The analysis's closed choices and defaults, importable without numpy or scipy.

The command line offers these before it imports the analysis (``hapticlab
--help`` stays fast); the analysis modules take them from here, so there is one
list of each.
"""

from __future__ import annotations

METHODS = ("fji", "rfji", "afji", "mfji", "gom", "erd", "twin")
"""Isolation methods of the unperturbed movement (``docs/analysis.md``)."""

FORCE_SOURCES = ("admittance", "sensor")
"""Where the measured external force of admittance-mode trials comes from:
``sensor`` the force sensor, ``-(f_sensor + M_handle xdd)`` (the default);
``admittance`` eq 25-26 on the measured kinematics (the paper's), exact only if
the apparatus renders the admittance exactly."""

DEFAULT_N_BOOT = 1000
"""Bootstrap replicates unless told otherwise."""
DEFAULT_LEVEL = 0.95
"""Confidence level of the percentile intervals."""
DEFAULT_SEED = 0
"""Seed of the replicate draws (reproducible intervals)."""
