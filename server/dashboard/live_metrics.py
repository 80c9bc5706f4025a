"""One marked phase's running figures in the live feed (:mod:`server.dashboard.live_feed`).

RMSE against the load cell (eq. 4.13) and e (eq. 5.1) as :class:`estimation.metrics.RunningError`
sums; beside them how sure the estimate was: the share of samples where the torque was
observable (the joint not held by friction), the 95 % interval's coverage of the load
cell's torque, and the note of a phase mostly held
(:func:`sessions.store.metrics.observability_note`, the same as the stored metrics').
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimation.metrics import RunningError
from sessions.store.metrics import observability_note


@dataclass
class PhaseMetric:
    """One marked phase's running figures (:class:`estimation.metrics.RunningError`)."""

    name: str
    t_start: float
    error: RunningError = field(default_factory=RunningError)
    n_flag: int = 0       # samples with a held flag
    n_held: int = 0       # of which held by friction
    n_band: int = 0       # samples with an interval and a load cell
    n_inside: int = 0     # of which the load cell's torque lies inside the interval

    def add_interval(self, held: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     tau_ext: np.ndarray) -> None:
        known = np.isfinite(held)
        self.n_flag += int(known.sum())
        self.n_held += int(np.count_nonzero(held[known] > 0.5))
        ok = np.isfinite(lo) & np.isfinite(hi) & np.isfinite(tau_ext)
        self.n_band += int(ok.sum())
        self.n_inside += int(np.count_nonzero((tau_ext[ok] >= lo[ok]) & (tau_ext[ok] <= hi[ok])))

    def as_dict(self) -> dict:
        """RMSE against the load cell (eq. 4.13) and e (eq. 5.1) so far in the phase; the
        share of samples the torque was observable (not held by friction), the 95 %
        interval's coverage of the load cell's torque, and the note of a phase mostly held
        (:func:`sessions.store.metrics.observability_note`)."""
        share = 1.0 - self.n_held / self.n_flag if self.n_flag else None
        return {"name": self.name, "t_start": self.t_start, "n": self.error.count,
                "rmse_nm": self.error.rmse_nm(), "e_percent": self.error.e_percent(),
                "observable_share": share,
                "coverage_95": self.n_inside / self.n_band if self.n_band else None,
                "note": observability_note(share, self.name)}
