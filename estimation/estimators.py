"""The estimator registry: names, parameters, and one interface for streaming and batch.

Three estimators of the thesis (chapter 2, tuned in chapter 4), each in its own module:

=====================  ==============================  =================================
name                   module                          thesis
=====================  ==============================  =================================
``momentum``           :mod:`estimation.momentum`        generalized momentum, eq. 2.3-2.9
``kalman``             :mod:`estimation.kalman`          linearized / extended Kalman
                                                         filter, eq. 2.13-2.29, 4.5-4.9
``kalman-momentum``    :mod:`estimation.kalman_momentum` combined filter, eq. 2.30-2.35,
                                                         4.10-4.12
=====================  ==============================  =================================

Every estimator returns ``tau_ankle_nm`` in DESIGN.md's sign convention (the thesis's
chapter 2 estimates ``tau_d = -tau_ankle``) and, for the Kalman filters, its standard
deviation from the covariance (NaN for the momentum observer)::

    est = make_estimator("kalman", profile, dt_s=0.0005, params={"q_tau": 1e-3})
    out = est.process(theta_rad, theta_dot_rad_s, tau_robot_nm)   # one frame, state kept
    out.tau_ankle_nm, out.tau_ankle_std_nm, out.extra
    est.reset()
    out = estimate_batch("kalman", profile, theta, theta_dot, tau_robot, dt_s=0.0005)

The friction torque enters every model as in the thesis, evaluated on the measured
velocity with the robot's torque as the applied torque (eq. 3.7, errata handled in
:func:`estimation.model.friction_torque`).

Parameters are plain floats with unit-carrying names; :func:`default_params` lists
them, :func:`parse_param_overrides` reads ``--param name=value`` strings. An unknown
name or a bad value raises :class:`~estimation.errors.ParameterError` naming it.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimation.errors import ParameterError
from estimation.model import SAMPLE_TIME_S
from estimation.profile import Profile

#: Estimator names, in the order the thesis presents them.
ESTIMATOR_NAMES = ("momentum", "kalman", "kalman-momentum")

_MODULES = {
    "momentum": "estimation.momentum",
    "kalman": "estimation.kalman",
    "kalman-momentum": "estimation.kalman_momentum",
}

#: Samples per chunk when a batch run reports progress.
BATCH_CHUNK_SAMPLES = 1 << 18


@dataclass
class EstimateOutput:
    """Estimates for one frame: arrays as long as the frame's inputs."""

    tau_ankle_nm: np.ndarray
    tau_ankle_std_nm: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)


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


def _module(name: str):
    if name not in _MODULES:
        raise ParameterError(f"unknown estimator {name!r}; choose one of "
                             f"{', '.join(ESTIMATOR_NAMES)}")
    return importlib.import_module(_MODULES[name])


def param_specs(name: str) -> dict[str, ParamSpec]:
    """The parameter table of an estimator (name -> :class:`ParamSpec`)."""
    return dict(_module(name).PARAMS)


def default_params(name: str) -> dict[str, float]:
    """The thesis's parameter values for estimator ``name``."""
    return {k: spec.default for k, spec in param_specs(name).items()}


def resolve_params(name: str, params: Mapping[str, Any] | None) -> dict[str, float]:
    """Defaults overlaid with ``params``, each checked; unknown names are refused."""
    specs = param_specs(name)
    out = {k: spec.default for k, spec in specs.items()}
    for key, value in (params or {}).items():
        if key not in specs:
            raise ParameterError(f"unknown parameter {key!r} for estimator {name!r}; "
                                 f"known: {', '.join(specs)}")
        out[key] = specs[key].check(key, value)
    return out


def parse_param_overrides(items: Iterable[str] | None, estimator: str | None = None
                          ) -> dict[str, float | str]:
    """Parse ``["name=value", ...]`` (the ``--param`` option) into a dict.

    Values are floats, except that a word (``propagation=extended``) is kept as a
    string for the parameter's own check. With ``estimator`` given, names and values
    are checked against that estimator; otherwise names must belong to some estimator.
    """
    out: dict[str, float | str] = {}
    known = (param_specs(estimator) if estimator is not None else
             {k: v for n in ESTIMATOR_NAMES for k, v in param_specs(n).items()})
    for item in items or ():
        name, sep, raw = str(item).partition("=")
        name, raw = name.strip(), raw.strip()
        if not sep or not name or not raw:
            raise ParameterError(f"--param expects name=value, got {item!r}")
        if name not in known:
            where = f"estimator {estimator!r}" if estimator else "any estimator"
            raise ParameterError(f"unknown parameter {name!r} for {where}; "
                                 f"known: {', '.join(known)}")
        try:
            value: float | str = float(raw)
        except ValueError:
            if known[name].choices is None:
                raise ParameterError(f"parameter {name!r} must be a number, "
                                     f"got {raw!r}") from None
            value = raw
        out[name] = known[name].check(name, value)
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


def kernel_constants(profile: Profile, dt_s: float, params: Mapping[str, float],
                     *own: float) -> np.ndarray:
    """A kernel's constant array: ``(Ts, *profile_constants, friction_load, *own)``.

    The shared prefix is the ``C_*`` layout of :mod:`estimation._kernels`; ``own`` are
    the estimator's constants that follow it (its ``*_`` indices there).
    """
    return np.array((check_dt(dt_s), *profile_constants(profile), params["friction_load"],
                     *own), dtype=np.float64)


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

    Subclasses set ``name`` and ``has_std`` and implement ``_reset_state`` and
    ``_run(theta, theta_dot, tau_robot) -> EstimateOutput`` (whose compiled path calls
    :func:`refuse_non_finite` when the kernel reports a non-finite sample). ``compiled=False`` runs
    the readable Python reference instead of the numba kernel (same numbers).
    """

    name = ""
    has_std = True

    def __init__(self, profile: Profile, dt_s: float = SAMPLE_TIME_S,
                 params: Mapping[str, Any] | None = None, *, compiled: bool = True):
        self.profile = profile
        self.dt_s = check_dt(dt_s)
        self.params = resolve_params(self.name, params)
        self.model = profile_constants(profile)
        self.compiled = bool(compiled)
        self.reset()

    def reset(self) -> None:
        """Forget the filter state; the next sample starts a new run."""
        self.samples_seen = 0
        self._reset_state()

    def process(self, theta_rad, theta_dot_rad_s, tau_robot_nm) -> EstimateOutput:
        """Estimate one frame of samples, carrying the filter state from the last call."""
        theta, theta_dot, tau_robot = as_frame(theta_rad, theta_dot_rad_s, tau_robot_nm,
                                               check_finite=not self.compiled)
        out = self._run(theta, theta_dot, tau_robot)
        self.samples_seen += theta.size
        return out

    def _reset_state(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _run(self, theta, theta_dot, tau_robot) -> EstimateOutput:  # pragma: no cover
        raise NotImplementedError


def make_estimator(name: str, profile: Profile, dt_s: float = SAMPLE_TIME_S,
                   params: Mapping[str, Any] | None = None, *, compiled: bool = True
                   ) -> Estimator:
    """A new stateful estimator ``name`` for ``profile`` at sample time ``dt_s``."""
    return _module(name).ESTIMATOR_CLASS(profile, dt_s, params, compiled=compiled)


def estimate_batch(name: str, profile: Profile, theta_rad, theta_dot_rad_s, tau_robot_nm,
                   dt_s: float = SAMPLE_TIME_S, params: Mapping[str, Any] | None = None,
                   progress: Callable[[int, int], Any] | None = None, *,
                   compiled: bool = True) -> EstimateOutput:
    """Run estimator ``name`` over whole arrays (a stored recording).

    Runs in chunks of :data:`BATCH_CHUNK_SAMPLES`, calling ``progress(done, total)``
    after each; the numbers equal those of one streaming run.
    """
    est = make_estimator(name, profile, dt_s, params, compiled=compiled)
    return run_chunked(est, theta_rad, theta_dot_rad_s, tau_robot_nm, progress)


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
    return EstimateOutput(
        tau_ankle_nm=np.concatenate([p.tau_ankle_nm for p in parts]),
        tau_ankle_std_nm=np.concatenate([p.tau_ankle_std_nm for p in parts]),
        extra={k: np.concatenate([p.extra[k] for p in parts]) for k in parts[0].extra},
    )
