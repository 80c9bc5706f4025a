"""What the three estimators share: parameters, frames, outputs and the estimator class.

- :class:`ParamSpec`: one parameter (default, unit, range, named choices) and its check;
  :func:`resolve` overlays a parameter table's defaults with checked overrides.
- :class:`ModelConstants`: the profile's model and ``friction_load``, the fields every
  estimator's constants start with (the ``C_*`` layout of :mod:`estimation._kernels`);
  each estimator adds its own in a :func:`constants_type` NamedTuple, read by name in the
  readable reference steps and passed to the compiled kernels as one float64 array.
- :func:`as_frame`: three equal-length finite float64 arrays, or a named error.
- :class:`Estimator`: ``process`` a frame (the numba kernel, or with ``compiled=False``
  the readable reference step sample after sample: same numbers), ``reset``, ``retune``
  (another I and B from the next sample on, the state kept), and the
  batch entry point :meth:`Estimator.estimate`. Subclasses give the parameter table, the
  kernel's name, the reference step and how their state and outputs are laid out.

The registry (names, ``make_estimator``, ``estimate_batch``) is :mod:`estimation.estimators`,
which imports the estimator modules; they import this module, never the registry.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from estimation.errors import ParameterError
from estimation.model import SAMPLE_TIME_S
from estimation.profile import Profile

#: Samples per chunk when a batch run reports progress.
BATCH_CHUNK_SAMPLES = 1 << 18


@dataclass
class EstimateOutput:
    """Estimates for one frame: arrays as long as the frame's inputs.

    With intervals (the default, :mod:`estimation.intervals`): ``tau_ankle_nm`` is the
    point, projected into what physics allows while the joint is held, inside its 95 %
    interval ``[tau_ankle_lo_nm, tau_ankle_hi_nm]``, itself inside the proven band
    ``[tau_ankle_min_nm, tau_ankle_max_nm]`` (while held, what static friction allows,
    widened by the profile's uncertainty; while moving, the interval); ``held`` is True
    where the joint is held by friction;
    ``extra["tau_ankle_raw_nm"]`` is the estimator's own value. Without intervals the
    interval fields are None and ``tau_ankle_nm`` is the estimator's own value.
    """

    tau_ankle_nm: np.ndarray
    tau_ankle_std_nm: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    tau_ankle_lo_nm: np.ndarray | None = None
    tau_ankle_hi_nm: np.ndarray | None = None
    held: np.ndarray | None = None
    tau_ankle_min_nm: np.ndarray | None = None
    tau_ankle_max_nm: np.ndarray | None = None

    def take(self, rows: np.ndarray) -> EstimateOutput:
        """The same output at ``rows`` only (a recording's own rows of a run over its full
        sample grid, lost rows filled)."""
        def pick(a):
            return None if a is None else a[rows]
        return EstimateOutput(
            pick(self.tau_ankle_nm), pick(self.tau_ankle_std_nm),
            {k: v[rows] for k, v in self.extra.items()}, pick(self.tau_ankle_lo_nm),
            pick(self.tau_ankle_hi_nm), pick(self.held), pick(self.tau_ankle_min_nm),
            pick(self.tau_ankle_max_nm))


@dataclass(frozen=True)
class ParamSpec:
    """One estimator parameter: default, unit, meaning and accepted range."""

    default: float
    unit: str
    doc: str
    minimum: float = -math.inf
    maximum: float = math.inf
    strictly_positive: bool = False
    choices: Mapping[str, float] | None = None

    def check(self, name: str, value: Any) -> float:
        if isinstance(value, str) and self.choices is not None:
            key = value.strip().lower()
            if key in self.choices:
                return float(self.choices[key])
            try:
                value = float(key)
            except ValueError:
                raise ParameterError(
                    f"parameter {name!r} must be one of {sorted(self.choices)} or "
                    f"{sorted(set(self.choices.values()))}, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating,
                                                             np.integer)):
            raise ParameterError(f"parameter {name!r} must be a number, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise ParameterError(f"parameter {name!r} must be finite, got {value!r}")
        if self.choices is not None and v not in set(self.choices.values()):
            raise ParameterError(f"parameter {name!r} must be one of "
                                 f"{sorted(set(self.choices.values()))} "
                                 f"({', '.join(sorted(self.choices))}), got {value!r}")
        if self.strictly_positive and not v > 0.0:
            raise ParameterError(f"parameter {name!r} must be > 0, got {value!r}")
        if v < self.minimum:
            raise ParameterError(f"parameter {name!r} must be >= {self.minimum:g}, "
                                 f"got {value!r}")
        if v > self.maximum:
            raise ParameterError(f"parameter {name!r} must be <= {self.maximum:g}, "
                                 f"got {value!r}")
        return v


#: The torque the friction model resists (eq. 3.7's ``tau_app``), shared by all estimators.
FRICTION_LOAD = ParamSpec(
    1.0, "", "torque eq. 3.7's stick/breakaway test uses: 0 = robot torque (thesis), "
    "1 = net torque (robot + estimated ankle - gravity - damping)",
    choices={"robot": 0.0, "thesis": 0.0, "net": 1.0})


#: What :meth:`Estimator.retune` accepts (the kernels divide by I; B may be 0).
PROFILE_INERTIA = ParamSpec(0.0, "kg m^2", "inertia I of the model", strictly_positive=True)
PROFILE_DAMPING = ParamSpec(0.0, "N m s/rad", "damping B of the model", minimum=0.0)


def resolve(specs: Mapping[str, ParamSpec], params: Mapping[str, Any] | None,
            estimator: str) -> dict[str, float]:
    """The defaults of ``specs`` overlaid with ``params``, each checked; unknown names refused."""
    out = {k: spec.default for k, spec in specs.items()}
    for key, value in (params or {}).items():
        if key not in specs:
            raise ParameterError(f"unknown parameter {key!r} for estimator {estimator!r}; "
                                 f"known: {', '.join(specs)}")
        out[key] = specs[key].check(key, value)
    return out


def check_dt(dt_s: float) -> float:
    if isinstance(dt_s, bool) or not isinstance(dt_s, (int, float, np.floating)):
        raise ParameterError(f"dt_s must be a number, got {dt_s!r}")
    dt = float(dt_s)
    if not (math.isfinite(dt) and 0.0 < dt <= 1.0):
        raise ParameterError(f"dt_s must be in (0, 1] s, got {dt_s!r}")
    return dt


def profile_constants(profile: Profile) -> tuple[float, ...]:
    """``(I, B, M, l, tau_s, tau_c, tau_v, delta)`` of a profile, the kernels' model."""
    if not isinstance(profile, Profile):
        raise ParameterError(f"profile must be an estimation.profile.Profile, "
                             f"got {type(profile).__name__}")
    g, f = profile.gravity, profile.friction
    return (profile.inertia_kg_m2, profile.damping_nm_s_per_rad, g.mass_kg, g.com_distance_m,
            f.static_nm, f.coulomb_nm, f.viscous_nm_s_per_rad, f.stick_velocity_rad_s)


#: The fields every estimator's constants start with, in the order of the kernels'
#: ``C_*`` indices (:mod:`estimation._kernels`): the sample time, the profile's model,
#: and ``friction_load`` (0 robot torque, 1 net torque; :data:`FRICTION_LOAD`).
MODEL_FIELDS = ("dt_s", "inertia_kg_m2", "damping_nm_s_per_rad", "mass_kg", "com_distance_m",
                "static_nm", "coulomb_nm", "viscous_nm_s_per_rad", "stick_velocity_rad_s",
                "friction_load")


_C_I = MODEL_FIELDS.index("inertia_kg_m2")
_C_B = MODEL_FIELDS.index("damping_nm_s_per_rad")


def constants_type(name: str, own_fields: Iterable[str]) -> type:
    """A NamedTuple of floats: :data:`MODEL_FIELDS` then an estimator's ``own_fields``.

    The readable reference steps read it by field name (``c.inertia_kg_m2``); as a tuple
    it is also the flat array the compiled kernels index (``np.array(c)``, the ``C_*``
    then the estimator's own indices of :mod:`estimation._kernels`).
    """
    return NamedTuple(name, [(f, float) for f in (*MODEL_FIELDS, *own_fields)])


def model_constants(profile: Profile, dt_s: float, params: Mapping[str, float]
                    ) -> tuple[float, ...]:
    """The :data:`MODEL_FIELDS` values: ``(Ts, *profile_constants, friction_load)``."""
    return (check_dt(dt_s), *profile_constants(profile), params["friction_load"])


_INPUT_LABELS = ("theta_rad", "theta_dot_rad_s", "tau_robot_nm")


def refuse_non_finite(arrays, index: int | None = None) -> None:
    """Raise the error for a frame holding a non-finite value (at ``index`` if known)."""
    bad = [label for label, a in zip(_INPUT_LABELS, arrays, strict=True)
           if not np.isfinite(a if index is None else a[index:index + 1]).all()]
    where = "" if index is None else f" at sample {index} of the frame"
    raise ParameterError(f"non-finite input in {', '.join(bad) or 'the frame'}{where}; "
                         f"frame refused, filter state unchanged")


def as_frame(theta_rad, theta_dot_rad_s, tau_robot_nm, *, check_finite: bool = True
             ) -> tuple[np.ndarray, ...]:
    """Three equal-length 1-D contiguous float64 arrays (length >= 1), all finite.

    A NaN would stay in a filter's state for good, so a frame holding one is refused
    (the compiled kernels check it themselves, before touching the state, so
    ``Estimator.process`` passes ``check_finite=False`` for them).
    """
    a = np.ascontiguousarray(theta_rad, dtype=np.float64)
    b = np.ascontiguousarray(theta_dot_rad_s, dtype=np.float64)
    c = np.ascontiguousarray(tau_robot_nm, dtype=np.float64)
    shape = a.shape
    if not (len(shape) == 1 and shape[0] >= 1 and b.shape == shape and c.shape == shape):
        a, b, c = (x.reshape(1) if x.ndim == 0 else x for x in (a, b, c))
        for label, x in zip(_INPUT_LABELS, (a, b, c), strict=True):
            if x.ndim != 1:
                raise ParameterError(f"{label} must be 1-D, got shape {x.shape}")
        if a.size < 1 or b.size != a.size or c.size != a.size:
            raise ParameterError(f"inputs must have one equal length >= 1, got "
                                 f"{[a.size, b.size, c.size]}")
    arrays = (a, b, c)
    if check_finite and not math.isfinite(float(arrays[0].sum() + arrays[1].sum()
                                                + arrays[2].sum())):
        refuse_non_finite(arrays)
    return arrays


class Estimator:
    """Common shape of the estimators: ``process`` frames, ``reset``, inspect the state.

    A subclass gives:

    - ``name``, ``has_std`` and ``PARAMS`` (its parameter table);
    - ``make_constants(profile, dt_s, params)``: its :func:`constants_type` tuple;
    - ``kernel_name``: its loop in :mod:`estimation._kernels`, called as
      ``kernel(theta, theta_dot, tau_robot, c, *kernel_state, *outputs)`` and returning -1
      or the index of a non-finite sample (then nothing is changed);
    - ``n_outputs`` (2 to 4) arrays per frame, and ``_output(*outputs) -> EstimateOutput``;
    - ``_reset_state`` (sets the state arrays and ``kernel_state``, the tuple of them the
      kernel updates in place), and for the reference path ``_load_state``,
      ``_reference_sample(state, theta, theta_dot, tau_robot) -> (state, outputs)`` and
      ``_store_state``.

    ``compiled=False`` runs the readable reference step sample after sample instead of
    the numba kernel (same numbers, tests compare them to 1e-12). ``intervals=True`` (the
    default) runs an :class:`estimation.intervals.IntervalTracker` on the estimator's own
    output in the same frames (``interval_params`` overrides its constants), so that
    every output carries its 95 % interval and the held flag (see :class:`EstimateOutput`);
    ``intervals=False`` gives the estimator alone.
    """

    name = ""
    has_std = True
    PARAMS: Mapping[str, ParamSpec] = {}
    kernel_name = ""
    n_outputs = 2
    kernel_state: tuple[np.ndarray, ...] = ()

    def __init__(self, profile: Profile, dt_s: float = SAMPLE_TIME_S,
                 params: Mapping[str, Any] | None = None, *, compiled: bool = True,
                 intervals: bool = True, interval_params: Mapping[str, Any] | None = None):
        self.profile = profile
        self.dt_s = check_dt(dt_s)
        self.params = resolve(self.PARAMS, params, self.name)
        self.model = profile_constants(profile)
        self.compiled = bool(compiled)
        if self.compiled:
            from estimation import _kernels  # numba loads with the first compiled estimator
            self._kernel = getattr(_kernels, self.kernel_name)
        self.intervals = None
        if intervals:
            from estimation.intervals import IntervalTracker
            self.intervals = IntervalTracker(profile, self.dt_s, interval_params,
                                             compiled=self.compiled)
        self.reset()

    @classmethod
    def make_constants(cls, profile: Profile, dt_s: float, params: Mapping[str, float]
                       ) -> tuple[float, ...]:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset(self) -> None:
        """Forget the filter state; the next sample starts a new run (retuned values stay)."""
        self.samples_seen = 0
        self.constants = self.make_constants(self.profile, self.dt_s, self.params)
        self.c = np.array(self.constants, dtype=np.float64)   # the kernels' flat layout
        self._reset_state()
        if getattr(self, "intervals", None) is not None:
            self.intervals.reset()
        tuned = getattr(self, "tuned", None)
        if tuned:
            self._set_model(tuned["inertia_kg_m2"], tuned["damping_nm_s_per_rad"])

    def retune(self, *, inertia_kg_m2: float | None = None,
               damping_nm_s_per_rad: float | None = None) -> dict[str, float] | None:
        """Use another inertia and/or damping from the next sample on, keeping the state.

        The constants array the kernels (and server/live/frames/frame_path.py) read is changed in
        place, with the interval tracker's; the state is carried over, mapped where it
        holds the inertia (:meth:`_retune_state`). Values equal to the current ones change
        nothing (not a bit). Returns ``{"old_*", "new_*"}`` of both, or None if unchanged.
        """
        old_i, old_b = self.constants.inertia_kg_m2, self.constants.damping_nm_s_per_rad
        new_i = old_i if inertia_kg_m2 is None else PROFILE_INERTIA.check(
            "inertia_kg_m2", inertia_kg_m2)
        new_b = old_b if damping_nm_s_per_rad is None else PROFILE_DAMPING.check(
            "damping_nm_s_per_rad", damping_nm_s_per_rad)
        if new_i == old_i and new_b == old_b:
            return None
        self._retune_state(old_i, new_i)
        self._set_model(new_i, new_b)
        self.tuned = {"inertia_kg_m2": new_i, "damping_nm_s_per_rad": new_b}
        return {"old_inertia_kg_m2": old_i, "new_inertia_kg_m2": new_i,
                "old_damping_nm_s_per_rad": old_b, "new_damping_nm_s_per_rad": new_b}

    def retune_plant(self, profile: Profile) -> dict[str, float] | None:
        """Use ``profile``'s friction levels and centre of mass from the next sample on,
        keeping the state: the profile check's observed values, where the robot no longer
        fits its profile (``talus worker --online-id-estimator``). The kernels' constants
        change in place, as in :meth:`retune`; the interval tracker keeps its own (the
        profile check widens those). Returns the old and new values, or None if unchanged."""
        new = {"com_distance_m": float(profile.gravity.com_distance_m),
               "static_nm": float(profile.friction.static_nm),
               "coulomb_nm": float(profile.friction.coulomb_nm)}
        old = {k: float(getattr(self.constants, k)) for k in new}
        if new == old:
            return None
        self.constants = self.constants._replace(**new)
        for k, v in new.items():
            self.c[MODEL_FIELDS.index(k)] = v
        m = self.model          # (I, B, M, l, tau_s, tau_c, tau_v, delta)
        self.model = (*m[:3], new["com_distance_m"], new["static_nm"], new["coulomb_nm"],
                      *m[6:])
        return {**{f"old_{k}": v for k, v in old.items()},
                **{f"new_{k}": v for k, v in new.items()}}

    def _set_model(self, inertia: float, damping: float) -> None:
        self.constants = self.constants._replace(inertia_kg_m2=inertia,
                                                 damping_nm_s_per_rad=damping)
        self.c[_C_I], self.c[_C_B] = inertia, damping     # in place: the kernels' array
        self.model = (inertia, damping, *self.model[2:])
        if self.intervals is not None:
            self.intervals.retune(inertia, damping)

    def _retune_state(self, old_inertia: float, new_inertia: float) -> None:
        """Map the state to a new inertia (the default: nothing holds it)."""

    def process(self, theta_rad, theta_dot_rad_s, tau_robot_nm) -> EstimateOutput:
        """Estimate one frame of samples, carrying the filter state from the last call."""
        theta, theta_dot, tau_robot = as_frame(theta_rad, theta_dot_rad_s, tau_robot_nm,
                                               check_finite=not self.compiled)
        out = self._run(theta, theta_dot, tau_robot)
        if self.intervals is not None:
            raw = out.tau_ankle_nm
            iv = self.intervals.process_checked(theta, theta_dot, tau_robot, raw)
            out.extra["tau_ankle_raw_nm"] = raw
            out.tau_ankle_nm = iv.tau_ankle_nm
            out.tau_ankle_lo_nm = iv.tau_ankle_lo_nm
            out.tau_ankle_hi_nm = iv.tau_ankle_hi_nm
            out.held = iv.held
            out.tau_ankle_min_nm = iv.tau_ankle_min_nm
            out.tau_ankle_max_nm = iv.tau_ankle_max_nm
        self.samples_seen += theta.size
        return out

    def _run(self, theta, theta_dot, tau_robot) -> EstimateOutput:
        n = theta.size
        empty = np.empty   # unrolled: a comprehension costs 0.3 us a frame, 15 % of a 1-sample one
        m = self.n_outputs
        outputs = ((empty(n), empty(n)) if m == 2 else (empty(n), empty(n), empty(n))
                   if m == 3 else (empty(n), empty(n), empty(n), empty(n)))
        if self.compiled:
            bad = self._kernel(theta, theta_dot, tau_robot, self.c, *self.kernel_state,
                               *outputs)
            if bad >= 0:
                refuse_non_finite((theta, theta_dot, tau_robot), bad)
        else:
            state = self._load_state()
            for k in range(n):
                state, values = self._reference_sample(state, theta[k], theta_dot[k],
                                                       tau_robot[k])
                for out, value in zip(outputs, values, strict=True):
                    out[k] = value
            self._store_state(state)
        return self._output(*outputs)

    @classmethod
    def estimate(cls, profile: Profile, theta_rad, theta_dot_rad_s, tau_robot_nm,
                 dt_s: float = SAMPLE_TIME_S, params: Mapping[str, Any] | None = None,
                 progress: Callable[[int, int], Any] | None = None, *,
                 compiled: bool = True, intervals: bool = True,
                 interval_params: Mapping[str, Any] | None = None) -> EstimateOutput:
        """Batch entry point: a new estimator over whole arrays (see :func:`run_chunked`)."""
        return run_chunked(cls(profile, dt_s, params, compiled=compiled, intervals=intervals,
                               interval_params=interval_params), theta_rad,
                           theta_dot_rad_s, tau_robot_nm, progress)

    # -- what a subclass implements ---------------------------------------------------------

    def _reset_state(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _load_state(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def _store_state(self, state) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _reference_sample(self, state, theta_rad: float, theta_dot_rad_s: float,
                          tau_robot_nm: float):  # pragma: no cover - abstract
        raise NotImplementedError

    def _output(self, *outputs: np.ndarray) -> EstimateOutput:  # pragma: no cover
        raise NotImplementedError


def run_chunked(est: Estimator, theta_rad, theta_dot_rad_s, tau_robot_nm,
                progress: Callable[[int, int], Any] | None = None,
                chunk: int = BATCH_CHUNK_SAMPLES) -> EstimateOutput:
    """Feed ``est`` whole arrays in chunks and concatenate the outputs."""
    theta, theta_dot, tau_robot = as_frame(theta_rad, theta_dot_rad_s, tau_robot_nm)
    n = theta.size
    if progress is None or n <= chunk:
        out = est.process(theta, theta_dot, tau_robot)
        if progress is not None:
            progress(n, n)
        return out
    parts: list[EstimateOutput] = []
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        parts.append(est.process(theta[start:stop], theta_dot[start:stop],
                                 tau_robot[start:stop]))
        progress(stop, n)
    def joined(name: str) -> np.ndarray | None:
        first = getattr(parts[0], name)
        return None if first is None else np.concatenate([getattr(p, name) for p in parts])

    return EstimateOutput(
        tau_ankle_nm=np.concatenate([p.tau_ankle_nm for p in parts]),
        tau_ankle_std_nm=np.concatenate([p.tau_ankle_std_nm for p in parts]),
        extra={k: np.concatenate([p.extra[k] for p in parts]) for k in parts[0].extra},
        tau_ankle_lo_nm=joined("tau_ankle_lo_nm"), tau_ankle_hi_nm=joined("tau_ankle_hi_nm"),
        held=joined("held"),
    )
