"""The registry: names, parameters, overrides and their errors."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.bench import BENCH_PROFILE
from estimation.errors import ParameterError
from estimation.estimators import (
    ESTIMATOR_NAMES,
    default_params,
    estimate_batch,
    make_estimator,
    parse_param_overrides,
)


def test_names_and_thesis_defaults(thesis):
    assert ESTIMATOR_NAMES == ("momentum", "kalman", "kalman-momentum")
    tuning = thesis["estimator_tuning"]
    k = default_params("kalman")
    assert [k["q_theta_dot"], k["q_theta"], k["q_tau"], k["q_int_tau"]] == \
        tuning["kalman"]["Q_diag"]
    assert [k["r_theta_dot"], k["r_theta"]] == tuning["kalman"]["R_diag"]
    assert k["disturbance_hz"] == tuning["disturbance_frequency_hz"]
    km = default_params("kalman-momentum")
    assert [km["q_p"], km["q_tau"]] == tuning["kalman_momentum"]["Q_diag"]
    assert km["r_p"] in tuning["kalman_momentum"]["R_printed"]
    assert default_params("momentum")["k_i"] in tuning["momentum_gain_k_i"]


def test_parse_overrides():
    assert parse_param_overrides(["k_i=0.85"]) == {"k_i": 0.85}
    assert parse_param_overrides(["propagation=linear", "q_tau = 2e-3"], "kalman") == \
        {"propagation": 0.0, "q_tau": 0.002}
    assert parse_param_overrides(["propagation=1"], "kalman") == {"propagation": 1.0}
    assert parse_param_overrides([]) == {}


@pytest.mark.parametrize("items,estimator,match", [
    (["k_i"], None, "name=value"),
    (["=3"], None, "name=value"),
    (["k_i="], None, "name=value"),
    (["nope=1"], None, "unknown parameter 'nope'"),
    (["k_i=1"], "kalman", "unknown parameter 'k_i' for estimator 'kalman'"),
    (["k_i=abc"], "momentum", "'k_i' must be a number"),
    (["k_i=nan"], "momentum", "'k_i' must be finite"),
    (["q_tau=inf"], "kalman", "'q_tau' must be finite"),
    (["k_i=-1"], "momentum", "'k_i' must be > 0"),
    (["r_theta=0"], "kalman", "'r_theta' must be > 0"),
    (["a_d=1"], "kalman-momentum", "'a_d' must be <= 0"),
    (["propagation=sideways"], "kalman", "'propagation' must be one of"),
    (["propagation=2"], "kalman", "'propagation' must be one of"),
    (["k_i=1"], "kalmann", "unknown estimator 'kalmann'"),
])
def test_parse_overrides_errors(items, estimator, match):
    with pytest.raises(ParameterError, match=match):
        parse_param_overrides(items, estimator)


def test_make_estimator_errors():
    with pytest.raises(ParameterError, match="unknown estimator 'ekf'"):
        make_estimator("ekf", BENCH_PROFILE)
    with pytest.raises(ParameterError, match="unknown parameter 'k_i' for estimator 'kalman'"):
        make_estimator("kalman", BENCH_PROFILE, params={"k_i": 1.0})
    with pytest.raises(ParameterError, match="dt_s"):
        make_estimator("kalman", BENCH_PROFILE, dt_s=0.0)
    with pytest.raises(ParameterError, match="'q_tau' must be finite"):
        estimate_batch("kalman", BENCH_PROFILE, [0.0], [0.0], [0.0], params={"q_tau": np.nan})
    est = make_estimator("kalman", BENCH_PROFILE)
    with pytest.raises(ParameterError, match="equal length"):
        est.process([0.0, 0.1], [0.0], [0.0])
    with pytest.raises(ParameterError, match="equal length"):
        est.process([], [], [])
    assert est.process(0.0, 0.0, 0.0).tau_ankle_nm.shape == (1,)

    for name in ESTIMATOR_NAMES:
        for compiled in (True, False):
            est = make_estimator(name, BENCH_PROFILE, compiled=compiled)
            est.process([0.0], [0.0], [0.0])
            state = {k: getattr(est, k).copy() for k in ("x", "P", "K", "s") if hasattr(est, k)}
            with pytest.raises(ParameterError, match="non-finite input in theta_dot_rad_s"):
                est.process([0.0, 0.0], [0.0, np.nan], [0.0, 0.0])
            with pytest.raises(ParameterError, match="non-finite input in tau_robot_nm"):
                est.process([0.0, 0.0], [0.0, 0.0], [np.inf, 0.0])
            for k, v in state.items():
                np.testing.assert_array_equal(getattr(est, k), v)
            assert est.samples_seen == 1
