"""The paper's reference numbers (Tables 3, 4 and 5) that the reports set beside a study's
own, and the paper's names of the three methods.

SPEC section 6: the paper's absolute numbers cannot all hold at once; compare the pattern.
"""

from __future__ import annotations

METHOD_LABEL = {"be_lmpc": "BE-LMPC", "grip": "Grip constraint", "fixed": "Fixed envelope"}
# Paper Table 4: mu -> first drift lap, final recoverable lap, lap time (s), max|beta| (deg),
# max rho_r, final state.
PAPER_TABLE4 = {0.6: (11, 12, 25.50, 16.49, 0.894, "Drift"),
                0.8: (None, 12, 25.25, 12.66, 0.699, "Limit grip"),
                1.0: (None, 12, 25.20, 11.50, 0.572, "Limit grip"),
                1.2: (None, 12, 25.10, 10.82, 0.483, "Limit grip")}  # fmt: skip
# Paper Table 5 (mu = 0.6): method -> lap time (s), max|beta| (deg), max rho_r, drift.
PAPER_TABLE5 = {"be_lmpc": (25.50, 16.49, 0.894, "Yes"), "grip": (26.70, 8.62, 0.697, "No"),
                "fixed": (26.75, 9.14, 0.727, "No")}  # fmt: skip
# Paper Table 3 (mu = 0.6, BE-LMPC): varied threshold -> (values, first drift laps).
PAPER_TABLE3 = {"beta_th_deg": ([6.0, 8.0, 10.0, 12.0], [11, 11, 11, 11]),
                "rho_th": ([0.75, 0.82, 0.90], [9, 11, None]),
                "t_d": ([0.20, 0.30, 0.50], [10, 11, 12])}  # fmt: skip
