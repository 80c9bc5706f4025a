"""The estimator registry: names, parameters, and one interface for streaming and batch.

Three estimators of the thesis (chapter 2, tuned in chapter 4), each in its own module
on the shared base :mod:`estimation.base`:

=====================  ==============================  =================================
name                   module                          thesis
=====================  ==============================  =================================
``momentum``           :mod:`estimation.momentum`        generalized momentum, eq. 2.3-2.9
``kalman``             :mod:`estimation.kalman`          linearized / extended Kalman
                                                         filter, eq. 2.13-2.29, 4.5-4.9
``kalman-momentum``    :mod:`estimation.kalman_momentum` combined filter, eq. 2.30-2.35,
                                                         4.10-4.12
=====================  ==============================  =================================

Every estimator returns ``tau_ankle_nm`` in the project's sign convention (docs/design.md:
theta > 0 dorsiflexion, torques positive in the same sense; the thesis's chapter 2
estimates ``tau_d = -tau_ankle``) and, for the Kalman filters, its standard deviation
from the covariance (NaN for the momentum observer)::

    est = make_estimator("kalman", profile, dt_s=SAMPLE_TIME_S, params={"q_tau": 1e-3})
    out = est.process(theta_rad, theta_dot_rad_s, tau_robot_nm)   # one frame, state kept
    out.tau_ankle_nm, out.tau_ankle_std_nm, out.extra
    est.reset()
    out = estimate_batch("kalman", profile, theta, theta_dot, tau_robot, dt_s=SAMPLE_TIME_S)

The friction torque enters every model as in the thesis, evaluated on the measured
velocity (eq. 3.7, errata handled in :func:`estimation.model.friction_torque`). The
applied torque its stick/breakaway test uses is set by ``friction_load``: by default
the net torque on the joint (robot + estimated ankle - gravity - damping), or with
``friction_load=robot`` the robot's torque alone, as the thesis does.

Parameters are plain floats with unit-carrying names; :func:`default_params` lists
them, :func:`parse_param_overrides` reads ``--param name=value`` strings. An unknown
name or a bad value raises :class:`~estimation.errors.ParameterError` naming it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

from estimation.base import (
    BATCH_CHUNK_SAMPLES,
    FRICTION_LOAD,
    EstimateOutput,
    Estimator,
    ParamSpec,
    as_frame,
    check_dt,
    profile_constants,
    refuse_non_finite,
    resolve,
    run_chunked,
)
from estimation.errors import ParameterError
from estimation.kalman import KalmanEstimator
from estimation.kalman_momentum import KalmanMomentumEstimator
from estimation.model import SAMPLE_TIME_S
from estimation.momentum import MomentumEstimator
from estimation.profile import Profile

__all__ = [
    "BATCH_CHUNK_SAMPLES", "ESTIMATORS", "ESTIMATOR_NAMES", "FRICTION_LOAD", "EstimateOutput",
    "Estimator", "ParamSpec", "as_frame", "check_dt", "default_params", "estimate_batch",
    "make_estimator", "param_specs", "parse_param_overrides", "profile_constants",
    "refuse_non_finite", "resolve_params", "run_chunked",
]

#: Estimator classes by name, in the order the thesis presents them.
ESTIMATORS: dict[str, type[Estimator]] = {
    cls.name: cls for cls in (MomentumEstimator, KalmanEstimator, KalmanMomentumEstimator)}

#: Estimator names, in the order the thesis presents them.
ESTIMATOR_NAMES = tuple(ESTIMATORS)


def _class(name: str) -> type[Estimator]:
    if name not in ESTIMATORS:
        raise ParameterError(f"unknown estimator {name!r}; choose one of "
                             f"{', '.join(ESTIMATOR_NAMES)}")
    return ESTIMATORS[name]


def param_specs(name: str) -> dict[str, ParamSpec]:
    """The parameter table of an estimator (name -> :class:`ParamSpec`)."""
    return dict(_class(name).PARAMS)


def default_params(name: str) -> dict[str, float]:
    """The thesis's parameter values for estimator ``name``."""
    return {k: spec.default for k, spec in param_specs(name).items()}


def resolve_params(name: str, params: Mapping[str, Any] | None) -> dict[str, float]:
    """Defaults overlaid with ``params``, each checked; unknown names are refused."""
    return resolve(param_specs(name), params, name)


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


def make_estimator(name: str, profile: Profile, dt_s: float = SAMPLE_TIME_S,
                   params: Mapping[str, Any] | None = None, *, compiled: bool = True,
                   intervals: bool = True, interval_params: Mapping[str, Any] | None = None
                   ) -> Estimator:
    """A new stateful estimator ``name`` for ``profile`` at sample time ``dt_s``.

    With ``intervals`` (the default) every output carries its 95 % interval and the held
    flag (:class:`~estimation.base.EstimateOutput`, :mod:`estimation.intervals`).
    """
    return _class(name)(profile, dt_s, params, compiled=compiled, intervals=intervals,
                        interval_params=interval_params)


def estimate_batch(name: str, profile: Profile, theta_rad, theta_dot_rad_s, tau_robot_nm,
                   dt_s: float = SAMPLE_TIME_S, params: Mapping[str, Any] | None = None,
                   progress: Callable[[int, int], Any] | None = None, *,
                   compiled: bool = True, intervals: bool = True,
                   interval_params: Mapping[str, Any] | None = None) -> EstimateOutput:
    """Run estimator ``name`` over whole arrays (a stored recording).

    Runs in chunks of :data:`BATCH_CHUNK_SAMPLES`, calling ``progress(done, total)``
    after each; the numbers equal those of one streaming run. ``intervals`` as
    :func:`make_estimator`.
    """
    return _class(name).estimate(profile, theta_rad, theta_dot_rad_s, tau_robot_nm, dt_s,
                                 params, progress, compiled=compiled, intervals=intervals,
                                 interval_params=interval_params)
