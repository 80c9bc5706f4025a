"""Talus's numerics: the ankle model, the three estimators, metrics, identification, simulator.

The main entry points are importable from here (loaded on first use, so that
``import estimation`` stays cheap and no submodule imports this package's names)::

    from estimation import make_estimator, estimate_batch, ESTIMATOR_NAMES
    est = make_estimator("kalman", profile)          # estimation.estimators
    out = est.process(theta_rad, theta_dot_rad_s, tau_robot_nm)

Packages and modules: :mod:`~estimation.model` (chapter 3's model, the sample period),
:mod:`~estimation.profile` (the profile JSON contract, the mock-up profile),
:mod:`~estimation.base` and :mod:`~estimation.estimators` (the estimators' base and
registry) beside :mod:`~estimation.momentum`, :mod:`~estimation.kalman`,
:mod:`~estimation.kalman_momentum` and their compiled loops :mod:`~estimation._kernels`;
:mod:`~estimation.metrics`, :mod:`~estimation.tuning`, :mod:`~estimation.bench`
(``talus bench``), :mod:`estimation.identify`, :mod:`estimation.sim` (the simulated
Anklebot) and :mod:`estimation.reproduce` (``talus reproduce``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from estimation.base import EstimateOutput
    from estimation.estimators import (
        ESTIMATOR_NAMES,
        default_params,
        estimate_batch,
        make_estimator,
        parse_param_overrides,
    )

#: Names re-exported from :mod:`estimation.estimators`, imported when first read.
_LAZY = ("ESTIMATOR_NAMES", "EstimateOutput", "default_params", "estimate_batch",
         "make_estimator", "parse_param_overrides")

__all__ = ["ESTIMATOR_NAMES", "EstimateOutput", "default_params", "estimate_batch",
           "make_estimator", "parse_param_overrides"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from estimation import estimators
        value = getattr(estimators, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'estimation' has no attribute {name!r}")
