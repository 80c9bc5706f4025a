"""Estimator tuning from a calibration run with a load cell (sec. 4.2, Test 1).

The thesis tunes each estimator by hand on mock-up Test 1 (``K_I`` of eq. 2.6, ``Q`` and
``R`` of eq. 4.8-4.9 and 4.11-4.12). Here the same choice is a search: the recording is
split in time into a training part (the first ``train_fraction``) and a held-out part,
and the parameters that minimise the RMSE of eq. 4.13 against the load cell on the
training part are kept::

    RMSE = sqrt( 1/N sum (tau_hat - tau_ext)^2 )                                 (4.13)

The search runs in log space over a few meaningful directions per estimator
(:data:`SEARCH_SPACES`): multipliers of groups of parameters (a decade is one unit) or
a parameter's own logarithm. A coarse grid (-1, 0, +1 decades around the start) picks
the basin, then Nelder-Mead refines it within bounds; every evaluation is one batch run
of the estimator over the training part (:func:`estimation.estimators.estimate_batch`,
the estimator alone: ``intervals=False``).
The held-out RMSE is then read on one run over the whole recording, so the filter
enters the held-out part with the state it has at the end of the training part.

    result = tune("kalman", profile, theta, theta_dot, tau_robot, tau_ext, dt_s=SAMPLE_TIME_S)
    result.params          # the tuned values, ready for --param name=value
    result.before, result.after   # {"train_rmse_nm": ..., "test_rmse_nm": ...}
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize

from estimation.errors import IdentificationError, ParameterError
from estimation.estimators import estimate_batch, resolve_params
from estimation.metrics import rmse
from estimation.model import SAMPLE_TIME_S
from estimation.profile import Profile


@dataclass(frozen=True)
class Direction:
    """One search coordinate ``x`` (decades).

    ``kind="scale"``: every parameter in ``targets`` is multiplied by ``10**x`` (start 0).
    ``kind="log"``: the single target is set to ``10**x`` (start at its log).
    """

    name: str
    targets: tuple[str, ...]
    kind: str = "scale"
    lo: float = -4.0
    hi: float = 4.0


#: What is searched for each estimator (the rest keeps its start value).
SEARCH_SPACES: dict[str, tuple[Direction, ...]] = {
    "momentum": (Direction("k_i", ("k_i",), "log", math.log10(0.02), math.log10(500.0)),),
    "kalman": (
        Direction("q_disturbance_scale", ("q_tau", "q_int_tau")),
        Direction("r_scale", ("r_theta_dot", "r_theta")),
        Direction("disturbance_hz", ("disturbance_hz",), "log", math.log10(0.02), 1.0),
    ),
    "kalman-momentum": (
        Direction("q_tau_scale", ("q_tau",)),
        Direction("r_p_scale", ("r_p",)),
    ),
}

DEFAULT_MAX_EVALUATIONS = 120
DEFAULT_WARMUP_S = 0.5


@dataclass
class TuneResult:
    """Chosen parameters and the RMSE before (start values) and after, train and held out."""

    estimator: str
    params: dict[str, float]
    start_params: dict[str, float]
    before: dict[str, float]
    after: dict[str, float]
    train_range_s: tuple[float, float]
    test_range_s: tuple[float, float]
    n_evaluations: int
    search: dict[str, float]
    history: list[dict[str, float]] = field(default_factory=list)

    @property
    def param_overrides(self) -> list[str]:
        """The tuned values as ``--param name=value`` arguments."""
        return [f"{k}={v:.6g}" for k, v in self.params.items()]

    @property
    def test_improvement_percent(self) -> float:
        b, a = self.before["test_rmse_nm"], self.after["test_rmse_nm"]
        return (b - a) / b * 100.0 if b > 0 else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "estimator": self.estimator, "params": self.params,
            "param_overrides": self.param_overrides, "start_params": self.start_params,
            "before": self.before, "after": self.after,
            "test_improvement_percent": self.test_improvement_percent,
            "train_range_s": list(self.train_range_s), "test_range_s": list(self.test_range_s),
            "n_evaluations": self.n_evaluations, "search_decades": self.search,
        }


def _apply(space: tuple[Direction, ...], start: Mapping[str, float], x: np.ndarray
           ) -> dict[str, float]:
    out: dict[str, float] = {}
    for d, xi in zip(space, x, strict=True):
        for target in d.targets:
            out[target] = (start[target] * 10.0 ** xi) if d.kind == "scale" else 10.0 ** xi
    return out


def _x0(space: tuple[Direction, ...], start: Mapping[str, float]) -> np.ndarray:
    x = []
    for d in space:
        if d.kind == "scale":
            x.append(0.0)
        else:
            v = start[d.targets[0]]
            if not v > 0:
                raise ParameterError(f"cannot search {d.name!r} in log space from {v!r}")
            x.append(float(np.clip(math.log10(v), d.lo, d.hi)))
    return np.asarray(x)


def tune(name: str, profile: Profile, theta_rad, theta_dot_rad_s, tau_robot_nm, tau_ext_nm,
         *, dt_s: float = SAMPLE_TIME_S, train_fraction: float = 0.5,
         params: Mapping[str, Any] | None = None,
         max_evaluations: int = DEFAULT_MAX_EVALUATIONS, warmup_s: float = DEFAULT_WARMUP_S,
         progress: Callable[[int, int, float], Any] | None = None) -> TuneResult:
    """Search estimator ``name``'s parameters to minimise the training RMSE (eq. 4.13).

    ``params`` are start values (default: the thesis's, :func:`default_params`); the
    parameters outside :data:`SEARCH_SPACES` keep them. ``progress(done, budget, best)``
    is called after each evaluation. Refuses a recording without a load-cell torque or
    too short to split.
    """
    if name not in SEARCH_SPACES:
        raise ParameterError(f"no tuning space for estimator {name!r}; "
                             f"known: {', '.join(SEARCH_SPACES)}")
    theta = np.asarray(theta_rad, dtype=float)
    theta_dot = np.asarray(theta_dot_rad_s, dtype=float)
    tau_robot = np.asarray(tau_robot_nm, dtype=float)
    if tau_ext_nm is None:
        raise IdentificationError("tuning needs a load-cell torque: the recording has no "
                                  "tau_ext_nm column")
    tau_ext = np.asarray(tau_ext_nm, dtype=float)
    n = theta.size
    if not (0.05 <= train_fraction <= 0.95):
        raise IdentificationError(f"train_fraction must be in [0.05, 0.95], got "
                                  f"{train_fraction!r}")
    if np.isfinite(tau_ext).sum() < 0.9 * n:
        raise IdentificationError("tau_ext_nm is mostly empty: tuning needs the load cell "
                                  "throughout the run")
    n_train = int(round(train_fraction * n))
    warm = int(round(warmup_s / dt_s))
    if n_train - warm < int(round(1.0 / dt_s)) or n - n_train < int(round(1.0 / dt_s)):
        raise IdentificationError(
            f"recording too short to tune: {n * dt_s:.3g} s; the training part (after a "
            f"{warmup_s:g}-s warm-up) and the held-out part need 1 s each")
    if not np.std(tau_ext[np.isfinite(tau_ext)]) > 0:
        raise IdentificationError("tau_ext_nm is constant: nothing to track")
    start = resolve_params(name, params)
    space = SEARCH_SPACES[name]
    train = slice(warm, n_train)

    def run(p: Mapping[str, float], stop: int) -> np.ndarray:
        # the estimator's own parameters, on the estimator alone (estimation.intervals, on
        # top of it, has its own constants)
        out = estimate_batch(name, profile, theta[:stop], theta_dot[:stop], tau_robot[:stop],
                             dt_s=dt_s, params=dict(p), intervals=False)
        return out.tau_ankle_nm

    history: list[dict[str, float]] = []
    best = [math.inf]

    def objective(x: np.ndarray) -> float:
        x = np.clip(x, [d.lo for d in space], [d.hi for d in space])
        p = {**start, **_apply(space, start, x)}
        try:
            est = run(p, n_train)
            value = rmse(est[train], tau_ext[train])
        except ParameterError:
            value = math.inf
        if not math.isfinite(value):
            value = math.inf
        best[0] = min(best[0], value)
        history.append({**{d.name: float(xi) for d, xi in zip(space, x, strict=True)},
                        "train_rmse_nm": value})
        if progress is not None:
            progress(len(history), max_evaluations, best[0])
        return value

    x0 = _x0(space, start)
    # coarse grid: -1, 0, +1 decade around the start in every direction
    grid = [x0 + np.asarray(o) for o in itertools.product((-1.0, 0.0, 1.0),
                                                          repeat=len(space))]
    scores = [objective(g) for g in grid]
    xb = grid[int(np.argmin(scores))]
    bounds = [(d.lo, d.hi) for d in space]
    remaining = max(max_evaluations - len(history), 10)
    if len(space) == 1:
        res = optimize.minimize_scalar(lambda s: objective(np.array([s])),
                                       bounds=(max(xb[0] - 1.0, space[0].lo),
                                               min(xb[0] + 1.0, space[0].hi)),
                                       method="bounded",
                                       options={"xatol": 0.01, "maxiter": remaining})
        xf = np.array([res.x])
    else:
        simplex = np.vstack([xb] + [xb + 0.5 * np.eye(len(space))[i]
                                    for i in range(len(space))])
        res = optimize.minimize(objective, xb, method="Nelder-Mead", bounds=bounds,
                                options={"initial_simplex": simplex, "xatol": 0.02,
                                         "fatol": 1e-5, "maxfev": remaining})
        xf = np.asarray(res.x)
    # keep the best point evaluated (the optimiser's last may be a little worse)
    k = int(np.argmin([h["train_rmse_nm"] for h in history]))
    xf = np.array([history[k][d.name] for d in space])
    tuned = {**start, **_apply(space, start, xf)}

    def scores_of(p: Mapping[str, float]) -> dict[str, float]:
        est = run(p, n)
        return {"train_rmse_nm": rmse(est[train], tau_ext[train]),
                "test_rmse_nm": rmse(est[n_train:], tau_ext[n_train:])}

    changed = {t: tuned[t] for d in space for t in d.targets}
    return TuneResult(
        estimator=name, params=changed, start_params={t: start[t] for t in changed},
        before=scores_of(start), after=scores_of(tuned),
        train_range_s=(warm * dt_s, n_train * dt_s), test_range_s=(n_train * dt_s, n * dt_s),
        n_evaluations=len(history),
        search={d.name: float(xi) for d, xi in zip(space, xf, strict=True)},
        history=history,
    )
