"""The metrics a report or an export shows: one home for their labels, units and codes.

A stored metrics row (``store.get_session(...)["metrics"][k]``) holds the error metrics
of :func:`estimation.metrics.summarize` at its top level and the dynamometry metrics of
:func:`estimation.dynamometry.session_dynamometry` under ``"dynamometry"``;
:func:`value` looks in both. Values are stored in SI units (rad, N m, J, W, s); a
:class:`MetricSpec` converts them for display (rad -> deg) and gives the UCUM unit of
the converted value, for FHIR's ``valueQuantity``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class MetricSpec:
    key: str                 # field in the stored row (or its "dynamometry" part)
    label: str               # what a clinician reads
    unit: str                # the unit printed beside the value
    ucum: str                # the same unit in UCUM (FHIR valueQuantity.code)
    scale: float = 1.0       # stored value * scale = displayed value
    std_key: str | None = None   # the field holding its standard uncertainty, if any
    digits: int = 2

    def display(self, row: Mapping[str, Any] | None) -> float | None:
        v = value(row, self.key)
        return None if v is None else v * self.scale

    def display_std(self, row: Mapping[str, Any] | None) -> float | None:
        if self.std_key is None:
            return None
        v = value(row, self.std_key)
        return None if v is None else v * self.scale

    def text(self, row: Mapping[str, Any] | None, with_unit: bool = True) -> str:
        """``"12.34 ± 0.56 N m"``, or ``"–"`` when there is no value."""
        v = self.display(row)
        if v is None:
            return "–"
        s = f"{v:.{self.digits}f}"
        u = self.display_std(row)
        if u is not None:
            s += f" ± {u:.{self.digits}f}"
        return f"{s} {self.unit}" if with_unit and self.unit else s


DEG = 180.0 / math.pi

#: Dynamometry and error metrics, in the order reports list them.
METRICS: tuple[MetricSpec, ...] = (
    MetricSpec("peak_active_dorsi_nm", "Peak active torque, dorsiflexion", "N m", "N.m",
               std_key="peak_active_dorsi_std_nm"),
    MetricSpec("peak_active_plantar_nm", "Peak active torque, plantarflexion", "N m", "N.m",
               std_key="peak_active_plantar_std_nm"),
    MetricSpec("mean_active_dorsi_nm", "Mean active torque, dorsiflexion", "N m", "N.m",
               std_key="mean_active_dorsi_std_nm"),
    MetricSpec("mean_active_plantar_nm", "Mean active torque, plantarflexion", "N m", "N.m",
               std_key="mean_active_plantar_std_nm"),
    MetricSpec("peak_active_dorsi_nm_per_kg", "Peak dorsiflexion torque per body mass",
               "N m/kg", "N.m/kg", digits=3),
    MetricSpec("peak_active_plantar_nm_per_kg", "Peak plantarflexion torque per body mass",
               "N m/kg", "N.m/kg", digits=3),
    MetricSpec("angle_at_peak_dorsi_rad", "Angle at peak dorsiflexion torque", "deg", "deg",
               scale=DEG, digits=1),
    MetricSpec("angle_at_peak_plantar_rad", "Angle at peak plantarflexion torque", "deg",
               "deg", scale=DEG, digits=1),
    MetricSpec("time_to_peak_dorsi_s", "Time to peak, dorsiflexion", "s", "s"),
    MetricSpec("time_to_peak_plantar_s", "Time to peak, plantarflexion", "s", "s"),
    MetricSpec("rom_rad", "Range of motion", "deg", "deg", scale=DEG, digits=1),
    MetricSpec("passive_stiffness_nm_per_rad", "Passive stiffness", "N m/rad", "N.m/rad",
               std_key="passive_stiffness_se_nm_per_rad"),
    MetricSpec("n_repetitions", "Repetitions", "", "1", digits=0),
    MetricSpec("mean_work_j", "Work per repetition", "J", "J", digits=3),
    MetricSpec("mean_power_w", "Mean power per repetition", "W", "W", digits=3),
    MetricSpec("fatigue_index_percent", "Fatigue index (work, last vs first third)", "%", "%",
               digits=1),
    MetricSpec("rmse_nm", "RMSE against the load cell (eq. 4.13)", "N m", "N.m"),
    MetricSpec("e_percent", "e, RMS vs robot torque (eq. 5.1)", "%", "%", digits=1),
)

BY_KEY = {m.key: m for m in METRICS}

#: The metrics a progress report follows across sessions.
TREND_KEYS = ("peak_active_dorsi_nm", "peak_active_plantar_nm", "rom_rad",
              "passive_stiffness_nm_per_rad", "mean_work_j", "fatigue_index_percent")


def value(row: Mapping[str, Any] | None, key: str) -> float | None:
    """``row[key]`` or ``row["dynamometry"][key]`` as a finite float, else None."""
    if not row:
        return None
    v = row.get(key)
    if v is None and isinstance(row.get("dynamometry"), Mapping):
        v = row["dynamometry"].get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None
