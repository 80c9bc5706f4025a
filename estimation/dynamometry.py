"""Dynamometry metrics of a phase or a session: what an isokinetic dynamometer reports.

Sign convention (docs/design.md): theta > 0 is dorsiflexion and every torque is
positive in the same sense. The *active* torque is the part of the estimated ankle
torque the subject produces (``tau_active = tau_ankle - tau_passive``). Torques in the
plantarflexion direction are reported as positive magnitudes in fields named
``*_plantar_*``; ``D`` is the set of samples with ``tau_active > 0`` (dorsiflexion),
``P`` those with ``tau_active < 0`` (plantarflexion).

Torque (per direction, ``D`` shown; ``P`` uses ``-tau_active``)::

    peak_active_dorsi_nm   = max_{i in D} tau_active_i
    mean_active_dorsi_nm   = 1/|D| * sum_{i in D} tau_active_i     (mean while pushing that way)
    peak_..._nm_per_kg     = peak / m_body
    angle_at_peak_..._rad  = theta at the peak sample
    time_to_peak_..._s     = mean over repetitions r of (t_peak(r) - t_start(r)); with no
                             complete repetition, t_peak - t_start of the phase

Uncertainty, from the per-sample standard deviation ``s_i`` of the active torque where
the estimator gives one: a peak carries the ``s`` of its sample; a mean carries
``1/|D| * sum s_i``, the standard error of a mean of fully correlated errors (an upper
bound: a filter's errors are strongly correlated from sample to sample).

Repetitions, their work and power, and the fatigue index: :mod:`estimation.repetitions`
(formulas there).

Range of motion: ``rom_rad = max theta - min theta``.

Waveform summary (what an export carries of the signals themselves)::

    rms_robot_nm = sqrt(mean(tau_robot^2)),   peak_robot_nm = max |tau_robot|
    rms_ankle_nm = sqrt(mean(tau_ankle^2)),   peak_ankle_nm = max |tau_ankle|

Passive stiffness (a Newey-West regression of the ankle torque on the angle) and the
torque-angle curve: :mod:`estimation.stiffness` (formulas there).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimation.errors import TalusInputError
from estimation.repetitions import (  # noqa: F401 - importable from here
    HYSTERESIS,
    MIN_CYCLE_RAD,
    Repetition,
    fatigue_index_percent,
    repetition_bounds,
    repetitions_of,
    work_j,
)
from estimation.stiffness import (  # noqa: F401 - importable from here
    HAC_WINDOW_S,
    N_ANGLE_BINS,
    StiffnessFit,
    passive_stiffness,
    torque_angle_curve,
)


class DynamometryError(TalusInputError):
    """Arrays of different lengths, or a non-physical body mass (the field is named)."""


# -- the metrics of one span ------------------------------------------------------------


@dataclass(frozen=True)
class Dynamometry:
    """Dynamometry metrics of one phase (or of the session); formulas in the module doc."""

    n_samples: int
    duration_s: float
    peak_active_dorsi_nm: float | None = None
    peak_active_dorsi_std_nm: float | None = None
    peak_active_plantar_nm: float | None = None
    peak_active_plantar_std_nm: float | None = None
    mean_active_dorsi_nm: float | None = None
    mean_active_dorsi_std_nm: float | None = None
    mean_active_plantar_nm: float | None = None
    mean_active_plantar_std_nm: float | None = None
    peak_active_dorsi_nm_per_kg: float | None = None
    peak_active_plantar_nm_per_kg: float | None = None
    angle_at_peak_dorsi_rad: float | None = None
    angle_at_peak_plantar_rad: float | None = None
    time_to_peak_dorsi_s: float | None = None
    time_to_peak_plantar_s: float | None = None
    rom_rad: float | None = None
    theta_min_rad: float | None = None
    theta_max_rad: float | None = None
    repetition_source: str | None = None
    n_repetitions: int = 0
    mean_work_j: float | None = None
    mean_power_w: float | None = None
    fatigue_index_percent: float | None = None
    passive_stiffness_nm_per_rad: float | None = None
    passive_stiffness_se_nm_per_rad: float | None = None
    passive_damping_nm_s_per_rad: float | None = None
    passive_stiffness_n_samples: int | None = None
    rms_robot_nm: float | None = None
    peak_robot_nm: float | None = None
    rms_ankle_nm: float | None = None
    peak_ankle_nm: float | None = None
    repetitions: tuple[Repetition, ...] = ()
    torque_angle: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: NaN and infinities become None, repetitions become dicts."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            if k == "repetitions":
                out[k] = [{a: _clean(b) for a, b in r.__dict__.items()} for r in v]
            elif k == "torque_angle":
                out[k] = {a: [_clean(x) for x in b] for a, b in v.items()}
            else:
                out[k] = _clean(v)
        return out


#: The scalar fields a table export carries (everything but the repetitions, the curve and
#: what the error metrics already have: n_samples, duration, rom).
EXPORT_FIELDS: tuple[str, ...] = tuple(
    f for f in Dynamometry.__dataclass_fields__
    if f not in ("n_samples", "duration_s", "rom_rad", "repetitions", "torque_angle"))


def _clean(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _opt(a: np.ndarray | None, n: int, name: str) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=float)
    if a.shape != (n,):
        raise DynamometryError(f"{name}: expected {n} values, got shape {a.shape}")
    return a if np.isfinite(a).any() else None


#: Channels of a batch the accumulator reads (all but ``t_s``, ``theta_rad`` and
#: ``tau_active_nm`` optional; the store's names).
CHANNELS = ("t_s", "theta_rad", "tau_active_nm", "tau_ankle_nm", "tau_passive_nm",
            "tau_robot_nm", "theta_ref_rad", "theta_dot_rad_s", "tau_active_std_nm")
#: What the block means keep (the cycle-based metrics are computed from them).
_KEEP = ("t_s", "theta_rad", "tau_active_nm", "tau_ankle_nm", "tau_passive_nm",
         "theta_ref_rad", "theta_dot_rad_s", "tau_active_std_nm")
#: Samples per block mean in the store: 100, 50 ms at 2 kHz (see DynamometryAccumulator).
STORE_BLOCK_SAMPLES = 100


@dataclass
class _Direction:
    """Running figures of ``sign * tau_active`` where it is > 0 (exact, every sample)."""

    n: int = 0
    total: float = 0.0
    std_total: float = 0.0
    std_n: int = 0
    peak: float = -math.inf
    angle: float = math.nan
    t_peak: float = math.nan
    peak_std: float = math.nan

    def add(self, t, th, v, std) -> None:
        pos = v > 0.0
        if not pos.any():
            return
        self.n += int(pos.sum())
        self.total += float(v[pos].sum())
        if std is not None:
            s = std[pos]
            ok = np.isfinite(s)
            self.std_total += float(s[ok].sum())
            self.std_n += int(ok.sum())
        k = int(np.argmax(np.where(pos, v, -np.inf)))
        if v[k] > self.peak:
            self.peak, self.angle, self.t_peak = float(v[k]), float(th[k]), float(t[k])
            self.peak_std = float(std[k]) if std is not None else math.nan


class DynamometryAccumulator:
    """The dynamometry metrics of one span, fed batch by batch (time-ordered).

    Exact over every sample: the peaks, means, angles at peak and their uncertainty, the
    range of motion and the waveform summary (running sums and extremes). The
    cycle-based metrics (repetitions, work, power, fatigue, time to peak), the passive
    stiffness and the torque-angle curve are computed at the end from means over blocks
    of ``block_samples`` samples, kept in memory: with the store's 100 (50 ms at 2 kHz)
    an hour costs under 10 MB (1.4 MB measured for 10 min). Against the per-sample
    figures (``block_samples=1``) a 0.25 Hz cycle's work agrees within 1 %: a block
    mean scales a sine by ``sinc(f * 50 ms) = 0.9997``, and it removes part of the
    noise whose positive part the per-sample sum would count as work; a linear fit is
    unchanged in expectation.
    Batches split anywhere give the same result (a partial block waits for the next).
    """

    def __init__(self, passive: bool = False, block_samples: int = 1):
        if block_samples < 1:
            raise DynamometryError(f"block_samples: must be >= 1, got {block_samples}")
        self.passive = passive
        self.block = int(block_samples)
        self.n = 0
        self.t_first = math.nan
        self.t_last = math.nan
        self.theta_min = math.inf
        self.theta_max = -math.inf
        self.dorsi = _Direction()
        self.plantar = _Direction()
        self._wave = {k: [0.0, 0, 0.0] for k in ("robot", "ankle")}   # sum sq, n, max |.|
        self._rest: dict[str, np.ndarray] = {}
        self._blocks = {k: np.empty(256) for k in _KEEP}   # the first _nb: block means
        self._nb = 0

    def add(self, batch: Mapping[str, np.ndarray]) -> None:
        """Add samples: ``batch`` maps :data:`CHANNELS` names to equal-length arrays."""
        t = np.asarray(batch["t_s"], dtype=float)
        n = t.size
        cols = {}
        for k in CHANNELS:
            v = batch.get(k)
            if v is None:
                cols[k] = np.full(n, np.nan)
                continue
            v = np.asarray(v, dtype=float)
            if v.shape != (n,):
                raise DynamometryError(f"{k}: expected {n} values, got shape {v.shape}")
            cols[k] = v
        ok = np.isfinite(t) & np.isfinite(cols["theta_rad"]) & np.isfinite(cols["tau_active_nm"])
        if not ok.all():
            cols = {k: v[ok] for k, v in cols.items()}
        t, th, tau = cols["t_s"], cols["theta_rad"], cols["tau_active_nm"]
        if t.size == 0:
            return
        if self.n == 0:
            self.t_first = float(t[0])
        self.t_last = float(t[-1])
        self.n += int(t.size)
        self.theta_min = min(self.theta_min, float(th.min()))
        self.theta_max = max(self.theta_max, float(th.max()))
        std = cols["tau_active_std_nm"]
        self.dorsi.add(t, th, tau, std)
        self.plantar.add(t, th, -tau, std)
        for name in ("robot", "ankle"):
            v = cols[f"tau_{name}_nm"]
            v = v[np.isfinite(v)]
            if v.size:
                w = self._wave[name]
                w[0] += float(np.sum(v * v))
                w[1] += int(v.size)
                w[2] = max(w[2], float(np.max(np.abs(v))))
        self._add_blocks({k: cols[k] for k in _KEEP})

    def _add_blocks(self, cols: dict[str, np.ndarray]) -> None:
        if self._rest:
            cols = {k: np.concatenate([self._rest[k], v]) for k, v in cols.items()}
        m = cols["t_s"].size // self.block * self.block
        self._rest = {k: v[m:].copy() for k, v in cols.items()}   # not a view of the batch
        if m:
            end = self._nb + m // self.block
            for k, v in cols.items():
                buf = self._blocks[k]
                # doubled when full, a spare slot kept: one array per channel whose unused
                # pages are never resident, not a trail of small ones pinning heap pages
                if end >= buf.size:
                    grown = np.empty(max(2 * buf.size, end + 1))
                    grown[:self._nb] = buf[:self._nb]
                    self._blocks[k] = buf = grown
                buf[self._nb:end] = _block_mean(v[:m], self.block)
            self._nb = end

    def block_means(self) -> dict[str, np.ndarray]:
        """The block means so far, the last partial block included (views, valid until the
        next :meth:`add`: the partial block's mean sits in the spare slot)."""
        out = {}
        for k in _KEEP:
            buf, tail = self._blocks[k], self._rest.get(k, ())
            if len(tail):
                buf[self._nb] = _block_mean(tail, tail.size)[0]
            out[k] = buf[:self._nb + (len(tail) > 0)]
        return out

    def result(self, body_mass_kg: float | None = None) -> Dynamometry:
        """The metrics (module docstring); ``body_mass_kg`` for the per-mass peaks."""
        if body_mass_kg is not None and not (math.isfinite(body_mass_kg) and body_mass_kg > 0):
            raise DynamometryError(f"body_mass_kg: must be a positive number, got {body_mass_kg!r}")
        if self.n < 2:
            return Dynamometry(n_samples=self.n, duration_s=0.0)
        b = self.block_means()
        th, tau = b["theta_rad"], b["tau_active_nm"]
        reps, source = repetitions_of(b)
        fit = None
        if self.passive and np.isfinite(b["tau_ankle_nm"]).any():
            fit = passive_stiffness(th, b["tau_ankle_nm"], b["theta_dot_rad_s"], b["t_s"])

        def direction(d: _Direction, key: str) -> dict[str, Any]:
            if d.n == 0:
                return {}
            ttp = [getattr(r, f"time_to_peak_{key}_s") for r in reps]
            ttp = [v for v in ttp if v is not None]
            return {"peak": d.peak, "mean": d.total / d.n, "angle": d.angle,
                    "peak_std": d.peak_std if math.isfinite(d.peak_std) else None,
                    "mean_std": d.std_total / d.std_n if d.std_n else None,
                    "ttp": float(np.mean(ttp)) if ttp else d.t_peak - self.t_first}

        dd, pp = direction(self.dorsi, "dorsi"), direction(self.plantar, "plantar")

        def per_kg(v: float | None) -> float | None:
            return None if v is None or body_mass_kg is None else v / body_mass_kg

        def wave(name: str) -> tuple[float | None, float | None]:
            sq, n, peak = self._wave[name]
            return (math.sqrt(sq / n), peak) if n else (None, None)

        works = [r.work_j for r in reps]
        return Dynamometry(
            n_samples=self.n,
            duration_s=self.t_last - self.t_first,
            peak_active_dorsi_nm=dd.get("peak"),
            peak_active_dorsi_std_nm=dd.get("peak_std"),
            peak_active_plantar_nm=pp.get("peak"),
            peak_active_plantar_std_nm=pp.get("peak_std"),
            mean_active_dorsi_nm=dd.get("mean"),
            mean_active_dorsi_std_nm=dd.get("mean_std"),
            mean_active_plantar_nm=pp.get("mean"),
            mean_active_plantar_std_nm=pp.get("mean_std"),
            peak_active_dorsi_nm_per_kg=per_kg(dd.get("peak")),
            peak_active_plantar_nm_per_kg=per_kg(pp.get("peak")),
            angle_at_peak_dorsi_rad=dd.get("angle"),
            angle_at_peak_plantar_rad=pp.get("angle"),
            time_to_peak_dorsi_s=dd.get("ttp"),
            time_to_peak_plantar_s=pp.get("ttp"),
            rom_rad=self.theta_max - self.theta_min,
            theta_min_rad=self.theta_min,
            theta_max_rad=self.theta_max,
            repetition_source=source if reps else None,
            n_repetitions=len(reps),
            mean_work_j=float(np.mean(works)) if works else None,
            mean_power_w=float(np.mean([r.mean_power_w for r in reps])) if reps else None,
            fatigue_index_percent=fatigue_index_percent(works),
            passive_stiffness_nm_per_rad=fit.stiffness_nm_per_rad if fit else None,
            passive_stiffness_se_nm_per_rad=fit.stiffness_se_nm_per_rad if fit else None,
            passive_damping_nm_s_per_rad=fit.damping_nm_s_per_rad if fit else None,
            passive_stiffness_n_samples=fit.n_samples if fit else None,
            rms_robot_nm=wave("robot")[0],
            peak_robot_nm=wave("robot")[1],
            rms_ankle_nm=wave("ankle")[0],
            peak_ankle_nm=wave("ankle")[1],
            repetitions=tuple(reps),
            torque_angle=torque_angle_curve(th, _or_none(b["tau_ankle_nm"]), tau,
                                            _or_none(b["tau_passive_nm"])),
        )


def _block_mean(v: np.ndarray, size: int) -> np.ndarray:
    if size == 1:
        return v.copy()
    with warnings.catch_warnings():   # an all-NaN block of an absent channel stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(v.reshape(-1, size), axis=1)


def _or_none(v: np.ndarray) -> np.ndarray | None:
    return v if np.isfinite(v).any() else None



def dynamometry(t_s: np.ndarray, theta_rad: np.ndarray, tau_active_nm: np.ndarray, *,
                tau_ankle_nm: np.ndarray | None = None,
                tau_passive_nm: np.ndarray | None = None,
                tau_robot_nm: np.ndarray | None = None,
                theta_ref_rad: np.ndarray | None = None,
                theta_dot_rad_s: np.ndarray | None = None,
                tau_active_std_nm: np.ndarray | None = None,
                body_mass_kg: float | None = None,
                passive: bool = False, block_samples: int = 1) -> Dynamometry:
    """The dynamometry metrics of one span of samples (a phase, or a whole session).

    ``passive`` says the subject was relaxed: the passive stiffness is then fitted on
    ``tau_ankle_nm`` (see :func:`passive_stiffness`). Samples where the time, angle or
    active torque is NaN are left out. One batch of :class:`DynamometryAccumulator`."""
    t = np.asarray(t_s, dtype=float)
    n = t.size
    batch = {"t_s": t, "theta_rad": theta_rad, "tau_active_nm": tau_active_nm}
    for name in ("theta_rad", "tau_active_nm"):
        if np.shape(batch[name]) != (n,):
            raise DynamometryError(f"{name}: expected {n} values, got shape "
                                   f"{np.shape(batch[name])}")
    for name, a in (("tau_ankle_nm", tau_ankle_nm), ("tau_passive_nm", tau_passive_nm),
                    ("tau_robot_nm", tau_robot_nm), ("theta_ref_rad", theta_ref_rad),
                    ("theta_dot_rad_s", theta_dot_rad_s),
                    ("tau_active_std_nm", tau_active_std_nm)):
        v = _opt(a, n, name)
        if v is not None:
            batch[name] = v
    if body_mass_kg is not None and not (math.isfinite(body_mass_kg) and body_mass_kg > 0.0):
        raise DynamometryError(f"body_mass_kg: must be a positive number, got {body_mass_kg!r}")
    acc = DynamometryAccumulator(passive=passive, block_samples=block_samples)
    acc.add(batch)
    return acc.result(body_mass_kg)


def active_std_nm(data: Mapping[str, np.ndarray]) -> np.ndarray | None:
    """The active torque's per-sample standard uncertainty from what a recording holds.

    The 95 % interval's half width ``(tau_ankle_hi_nm - tau_ankle_lo_nm) / (2 * 1.96)``
    where the estimator gives an interval (it includes what friction hides), else
    ``tau_active_std_nm`` or ``tau_ankle_std_nm``; None without any."""
    lo, hi = data.get("tau_ankle_lo_nm"), data.get("tau_ankle_hi_nm")
    if lo is not None and hi is not None:
        w = (np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float)) / (2.0 * 1.959964)
        if np.isfinite(w).any():
            return w
    for key in ("tau_active_std_nm", "tau_ankle_std_nm"):
        v = data.get(key)
        if v is not None and np.isfinite(np.asarray(v, dtype=float)).any():
            return np.asarray(v, dtype=float)
    return None


def store_batch(batch: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A batch of the store's channels with ``tau_active_std_nm`` from :func:`active_std_nm`."""
    out = {k: batch[k] for k in CHANNELS if k in batch}
    std = active_std_nm(batch)
    if std is not None:
        out["tau_active_std_nm"] = std
    return out


def session_result(phases: Sequence[tuple[str, DynamometryAccumulator]],
                   overall: DynamometryAccumulator,
                   body_mass_kg: float | None = None) -> dict[str, Any]:
    """``{"phases": [dict, ...], "overall": dict}`` of per-phase accumulators (with their
    modes) and the whole session's.

    The session's passive stiffness pools the block means of every ``passive`` phase;
    its repetition metrics (count, work, power, fatigue index, time to peak) pool the
    repetitions of the other (active) phases, in order, when there are any: a relaxed
    subject's "work" is noise."""
    results = [(mode, acc.result(body_mass_kg)) for mode, acc in phases]
    out = overall.result(body_mass_kg).to_dict()
    active = [r for mode, r in results if mode != "passive"]
    if active:
        reps = [r for m in active for r in m.repetitions]
        works = [r.work_j for r in reps]

        def mean_of(key: str) -> float | None:
            v = [getattr(r, key) for r in reps if getattr(r, key) is not None]
            return float(np.mean(v)) if v else None

        out.update(
            n_repetitions=len(reps),
            repetition_source=next((m.repetition_source for m in active
                                    if m.repetition_source), None),
            mean_work_j=float(np.mean(works)) if works else None,
            mean_power_w=mean_of("mean_power_w"),
            fatigue_index_percent=fatigue_index_percent(works),
            time_to_peak_dorsi_s=mean_of("time_to_peak_dorsi_s"),
            time_to_peak_plantar_s=mean_of("time_to_peak_plantar_s"),
            repetitions=[{**{a: _clean(b) for a, b in r.__dict__.items()}, "index": j + 1}
                         for j, r in enumerate(reps)])
    passive = [acc.block_means() for mode, acc in phases if mode == "passive"]
    passive = [b for b in passive if b["t_s"].size]
    if passive:
        cat = passive[0] if len(passive) == 1 else {
            k: np.concatenate([b[k] for b in passive]) for k in _KEEP}
        fit = passive_stiffness(cat["theta_rad"], cat["tau_ankle_nm"], cat["theta_dot_rad_s"],
                                cat["t_s"])
        if fit is not None:
            out.update(passive_stiffness_nm_per_rad=fit.stiffness_nm_per_rad,
                       passive_stiffness_se_nm_per_rad=fit.stiffness_se_nm_per_rad,
                       passive_damping_nm_s_per_rad=fit.damping_nm_s_per_rad,
                       passive_stiffness_n_samples=fit.n_samples)
    return {"phases": [r.to_dict() for _, r in results], "overall": out}


def session_dynamometry(data: Mapping[str, np.ndarray],
                        phases: Sequence[tuple[str, np.ndarray]],
                        body_mass_kg: float | None = None,
                        block_samples: int = 1) -> dict[str, Any]:
    """Per-phase and whole-session metrics of a recording held in memory.

    ``data`` maps the store's channel names (``t_s, theta_rad, theta_dot_rad_s,
    theta_ref_rad, tau_ankle_nm, tau_passive_nm, tau_active_nm, tau_robot_nm``, optional
    ``tau_ankle_std_nm`` or ``tau_ankle_lo_nm``/``tau_ankle_hi_nm``) to arrays;
    ``phases`` gives ``(mode, sample indices)`` per phase. See :func:`session_result`."""
    batch = store_batch(data)
    accs = []
    for mode, idx in phases:
        acc = DynamometryAccumulator(passive=mode == "passive", block_samples=block_samples)
        acc.add({k: np.asarray(v)[idx] for k, v in batch.items()})
        accs.append((mode, acc))
    overall = DynamometryAccumulator(block_samples=block_samples)
    overall.add(batch)
    return session_result(accs, overall, body_mass_kg)
