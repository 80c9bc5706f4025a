"""The thesis's numbers the reproduction sets its results beside, in one place.

Table 3 (sec. 4.3, RMSE per phase of mock-up test 2 in N m), the lags of sec. 4.2
(fig. 18, the momentum observer with K_I 0.85 and the combined filter, "left" / "right"
in s), eq. 5.1's ``e`` of chapter 5 (%, active phases of tests 1-3) and the passive
phases' peak estimated ankle torque (N m, sec. 5.2-5.3). The tests read the same numbers
from the reference JSON of the thesis's parameters.
"""

from __future__ import annotations

#: Table 3: RMSE (eq. 4.13) per phase, K_v 30 / 60 / 90, N m.
THESIS_TABLE3 = {"momentum": [0.6353, 1.1960, 1.6097], "kalman": [0.3697, 0.3969, 0.4052],
                 "kalman-momentum": [0.4791, 0.9831, 1.2149]}
#: Sec. 4.2, fig. 18: "left" / "right" lags of the estimates, s.
THESIS_LAGS = {"momentum k_i=0.85": (0.35, 0.75), "kalman-momentum": (0.25, 0.53)}
#: Sec. 4.2, what the text says of each estimate's phase (report wording).
THESIS_TEST1 = {"momentum k_i=4": "close in phase, larger amplitude",
                "momentum k_i=0.85": "0.35 (left) / 0.75 (right)",
                "kalman": "in phase",
                "kalman-momentum": "0.25 (left) / 0.53 (right)"}
#: Eq. 5.1's e of the Kalman estimate in the active phase of tests 1-3, %.
THESIS_E = {"ankle-test1": 43.23, "ankle-test2": 38.94, "ankle-test3": 31.93}
#: Peak estimated ankle torque in the passive phase of tests 1-2, N m.
THESIS_PASSIVE_PEAK = {"ankle-test1": 1.2, "ankle-test2": 1.49}
