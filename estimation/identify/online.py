"""Online impedance tracking during therapy: recursive least squares with forgetting.

The same equation as the friction-aware offline fit
(:mod:`estimation.identify.friction_aware`), with the profile's friction taken out::

    I theta_dd + B theta_d + K theta + c = tau_robot - tau_G - tau_c sgn(theta_d) - tau_v theta_d

frame by frame. Each frame is processed with the offline fit's own rows and regressors
(:func:`~estimation.identify.friction_design.design`: zero-phase filters, the hold of the
torque, rows clear of sticks and reversals) in a window of ``MARGIN_S`` of history and
lookahead around it, so its rows reach the fit ``MARGIN_S`` late and online and offline
see the same equation: rows ``x = [G theta_dd, G theta_d, G theta, 1]``,
``y = G(tau - tau_G - tau_c s) - tau_v G theta_d``.

Recursive least squares with exponential forgetting ``lambda = exp(-dt / T_f)`` and a
prior that is never forgotten (regularised forgetting: an unexcited direction falls back
to the prior instead of winding up). In information form, per sample::

    D_k = lambda D_{k-1} + w_k x_k x_k',        d_k = lambda d_{k-1} + w_k x_k y_k
    R_k = D_k / (sigma^2 kappa) + R_0,          p_k = R_k^{-1} (d_k / (sigma^2 kappa) + R_0 p_0)
    Cov(p_k) = R_k^{-1}

``w_k`` is 1 on a usable row and 0 elsewhere, ``sigma^2`` the equation error's variance
(an exponentially weighted mean of the a-priori residuals), ``kappa = fs / (2 f_G)`` the
number of correlated rows per independent one. A frame of ``n`` samples is one
vectorised update (``lambda^(n-1-i)`` weights), identical to ``n`` single-sample updates.

The prior for a new subject scales the thesis's case-study ankle (68 kg: K 29.78 N m/rad,
B 1.992 N m s/rad, I 0.04 kg m^2) with body mass, ``PRIOR_RELATIVE_SD`` wide
(:func:`body_mass_prior`); a known subject starts from its profile (:func:`profile_prior`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimation.errors import IdentificationError
from estimation.identify.active import ActiveStiffness, ActiveStiffnessFilter
from estimation.identify.friction_design import FIT_FILTER_HZ, angle_noise_rad, design
from estimation.identify.impedance import ImpedanceValues
from estimation.model import SAMPLE_TIME_S
from estimation.profile import FrictionParams, GravityParams, Profile

#: Each frame is processed in a window with this much history and lookahead, s: the
#: zero-phase filters' edge effects stay inside it; rows are fed this late.
MARGIN_S = 0.03
#: Frames are gathered until this many new rows are ready (amortises a window's cost when
#: the caller sends one sample at a time).
PROCESS_EVERY = 20
FORGETTING_S = 3.0
#: Memory of the equation error's running variance, s.
SIGMA_MEMORY_S = 2.0
#: The case-study ankle (sec. 3.4.1) and the body mass it belongs to (Table 1).
CASE_STUDY = {"inertia_kg_m2": 0.04, "damping_nm_s_per_rad": 1.992,
              "stiffness_nm_per_rad": 29.78}
CASE_STUDY_BODY_MASS_KG = 68.0
PRIOR_RELATIVE_SD = {"inertia_kg_m2": 0.3, "damping_nm_s_per_rad": 0.6,
                     "stiffness_nm_per_rad": 0.6}
#: Prior on the offset c (N m): wide.
PRIOR_OFFSET_SD_NM = 5.0
#: Prior on the torque/angle timing offset dT (s), the offline fit's last column.
PRIOR_DELAY_SD_S = 1e-3
PARAMS = ("inertia_kg_m2", "damping_nm_s_per_rad", "stiffness_nm_per_rad", "offset_nm",
          "torque_delay_s")
#: Columns of :class:`~estimation.identify.friction_design.Design`'s ``X`` for PARAMS
#: (its column 4, the Coulomb level, stays the profile's online).
_DESIGN_COLUMNS = np.array([0, 1, 2, 3, 5])


@dataclass(frozen=True)
class ImpedancePrior:
    """Prior mean and standard deviation of ``I, B, K`` (profile field names) and ``c``."""

    mean: dict[str, float]
    sd: dict[str, float]
    source: str

    def vectors(self) -> tuple[np.ndarray, np.ndarray]:
        m = np.array([self.mean.get(k, 0.0) for k in PARAMS])
        default_sd = {"offset_nm": PRIOR_OFFSET_SD_NM, "torque_delay_s": PRIOR_DELAY_SD_S}
        s = np.array([self.sd.get(k, default_sd.get(k, PRIOR_OFFSET_SD_NM)) for k in PARAMS])
        return m, s


def body_mass_prior(body_mass_kg: float, *, inertia_kg_m2: float | None = None
                    ) -> ImpedancePrior:
    """The case-study ankle scaled by body mass (``inertia_kg_m2`` from a robot profile)."""
    if not (math.isfinite(body_mass_kg) and 10.0 <= body_mass_kg <= 300.0):
        raise IdentificationError(f"body_mass_kg must be in 10..300, got {body_mass_kg!r}")
    r = body_mass_kg / CASE_STUDY_BODY_MASS_KG
    mean = {k: v * r for k, v in CASE_STUDY.items()}
    if inertia_kg_m2 is not None:
        mean["inertia_kg_m2"] = float(inertia_kg_m2)
    mean["offset_nm"] = 0.0
    sd = {k: PRIOR_RELATIVE_SD[k] * mean[k] for k in CASE_STUDY}
    sd["offset_nm"] = PRIOR_OFFSET_SD_NM
    return ImpedancePrior(mean, sd, f"body mass {body_mass_kg:g} kg (case study x {r:.3g})")


def profile_prior(profile: Profile, relative_sd: float = 0.2) -> ImpedancePrior:
    """A known subject's profile as the prior, ``relative_sd`` wide."""
    mean = {"inertia_kg_m2": profile.inertia_kg_m2,
            "damping_nm_s_per_rad": profile.damping_nm_s_per_rad,
            "stiffness_nm_per_rad": profile.stiffness_nm_per_rad, "offset_nm": 0.0}
    sd = {k: relative_sd * max(abs(v), 1e-3) for k, v in mean.items()}
    sd["offset_nm"] = PRIOR_OFFSET_SD_NM
    return ImpedancePrior(mean, sd, "profile")


@dataclass(frozen=True)
class TrackedImpedance(ImpedanceValues):
    """The tracker's estimate after a frame: values, standard errors, how much it saw."""

    t_s: float
    inertia_kg_m2: float
    damping_nm_s_per_rad: float
    stiffness_nm_per_rad: float
    offset_nm: float
    inertia_se_kg_m2: float
    damping_se_nm_s_per_rad: float
    stiffness_se_nm_per_rad: float
    rows_used: int
    samples_seen: int
    moving_share: float

    def to_dict(self) -> dict[str, float | int]:
        return dict(self.__dict__)


def rls_frame(D: np.ndarray, d: np.ndarray, X: np.ndarray, y: np.ndarray, w: np.ndarray,
              lam: float, forget: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One frame of exponentially forgetting least squares: ``D = sum lambda^(k-i) w x x'``.

    ``X`` (n x p) rows, ``y`` (n), ``w`` (n) row weights; equal to ``n`` single-sample
    updates ``D = lambda^f D + w x x'``, ``d = lambda^f d + w x y`` where ``f`` (``forget``,
    default all 1) is 0 for samples during which the fit is held (nothing forgotten).
    """
    f = np.ones(y.size) if forget is None else np.asarray(forget, dtype=float)
    # the exponent of sample i: how many forgetting samples come after it
    after = np.r_[np.cumsum(f[::-1])[::-1][1:], 0.0]
    decay = lam ** after * w                                        # lambda^(...) w_i
    lam_n = lam ** float(f.sum())
    D = lam_n * D + (X * decay[:, None]).T @ X                      # D = l^n D + sum ...
    d = lam_n * d + X.T @ (decay * y)
    return D, d


class OnlineImpedanceTracker:
    """Frame-at-a-time tracker of ``I, B, K`` (see the module docstring).

    ``update(theta_rad, tau_robot_nm, learn=True)`` takes the next frame (any length)
    and returns a :class:`TrackedImpedance`; with ``learn=False`` (active phases) the
    filters run on but the fit is held. ``track_inertia=False`` (default) keeps I at the
    prior's mean: slow passive movement carries almost no inertial torque
    (``I theta_dd`` is a few mN m on the thesis's 0.25-Hz sine), so a tracked I would
    follow the model's small errors; a perturbation phase can track it.
    """

    def __init__(self, friction: FrictionParams, prior: ImpedancePrior, *,
                 dt_s: float = SAMPLE_TIME_S, gravity: GravityParams | None = None,
                 forgetting_s: float = FORGETTING_S, track_inertia: bool = False):
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise IdentificationError(f"dt_s must be > 0, got {dt_s!r}")
        if not (math.isfinite(forgetting_s) and forgetting_s > 0):
            raise IdentificationError(f"forgetting_s must be > 0, got {forgetting_s!r}")
        self.friction = friction
        self.prior = prior
        self.gravity = gravity
        self.dt_s = float(dt_s)
        fs = 1.0 / self.dt_s
        self.fs_hz = fs
        self.lam = math.exp(-self.dt_s / forgetting_s)
        self.kappa = fs / (2.0 * FIT_FILTER_HZ)
        self.margin = max(int(round(MARGIN_S * fs)), 8)
        m, s = prior.vectors()
        self.track_inertia = bool(track_inertia)
        #: Without inertia tracking I stays the prior's and I G theta_dd joins the target.
        self.fixed_inertia_kg_m2 = float(m[0])
        self._cols = np.arange(5) if self.track_inertia else np.arange(1, 5)
        self._prior_mean = m
        self.R0 = np.diag(1.0 / s[self._cols] ** 2)
        self.r0 = self.R0 @ m[self._cols]
        #: The active phases' stiffness filter (:mod:`estimation.identify.active`), fed the
        #: rows of samples not learnt from while it runs; None: off.
        self.active: ActiveStiffnessFilter | None = None
        self.reset()

    def reset(self) -> None:
        """Back to the prior; filters restart at the next sample."""
        p = self._cols.size
        self.D = np.zeros((p, p))
        self.d = np.zeros(p)
        self.sigma2 = None
        self._solve()
        self.samples_seen = 0
        self.rows_used = 0
        self.moving_seen = 0
        self._theta = np.zeros(0)
        self._tau = np.zeros(0)
        self._learn = np.zeros(0, dtype=bool)
        self._fresh_from = self.margin      # first row of the buffer not yet fed
        self._noise_sum = 0.0
        self._noise_n = 0
        if getattr(self, "active", None) is not None:
            self.active.stop()

    def update(self, theta_rad, tau_robot_nm, learn: bool = True) -> TrackedImpedance:
        """Process one frame of samples; return the estimate after it."""
        theta = np.asarray(theta_rad, dtype=float).ravel()
        tau = np.asarray(tau_robot_nm, dtype=float).ravel()
        if theta.size != tau.size:
            raise IdentificationError(f"theta_rad and tau_robot_nm differ in length "
                                      f"({theta.size} vs {tau.size})")
        if theta.size == 0:
            return self.estimate()
        if not (np.isfinite(theta).all() and np.isfinite(tau).all()):
            raise IdentificationError("a frame holds non-finite angle or torque samples")
        self._theta = np.r_[self._theta, theta]
        self._tau = np.r_[self._tau, tau]
        self._learn = np.r_[self._learn, np.full(theta.size, bool(learn))]
        self.samples_seen += theta.size
        m = self.margin
        n = self._theta.size
        if n - m - self._fresh_from >= PROCESS_EVERY and n >= 2 * m + 1:
            # the angle noise (motion threshold): a running mean of the windows' readings
            w_noise = angle_noise_rad(self._theta[self._fresh_from - m:])
            self._noise_sum += w_noise * (n - m - self._fresh_from)
            self._noise_n += n - m - self._fresh_from
            d = design(self._theta, self._tau, self.fs_hz, self.friction, self.gravity,
                       self.friction.coulomb_nm, edge_samples=m,
                       noise_rad=self._noise_sum / self._noise_n)
            new = np.arange(self._fresh_from, n - m)          # rows not fed before
            ok = d.rows[new] & self._learn[new]
            X = d.X[new][:, _DESIGN_COLUMNS[self._cols]]
            y = d.y[new]
            if not self.track_inertia:
                y = y - self.fixed_inertia_kg_m2 * d.X[new, 0]
            self.moving_seen += int(d.moving[new].sum())
            if self.active is not None and self.active.running:
                self._feed_active(d, new, n)
            self._fit(X, y, ok, self._learn[new])
            # keep 2 m samples: the next window's first new row then has m before it
            keep = 2 * m
            self._theta = self._theta[-keep:]
            self._tau = self._tau[-keep:]
            self._learn = self._learn[-keep:]
            self._fresh_from = keep - m
        return self.estimate()

    def _feed_active(self, d, new: np.ndarray, n: int) -> None:
        """Rows of held samples to the active filter: ``z = y - I x_dd - B x_d - c``."""
        p = self._prior_mean.copy()
        p[self._cols] = self.p
        held = new[~self._learn[new]]          # every held sample: the band regression's
        if held.size:
            Xh = d.X[held]
            zh = d.y[held] - p[0] * Xh[:, 0] - p[1] * Xh[:, 1] - p[3]
            self.active.feed_band(Xh[:, 2], Xh[:, 1], zh, self.samples_seen - n + held)
        idx = new[d.rows[new] & ~self._learn[new]]
        if idx.size == 0:
            return
        X = d.X[idx]
        z = d.y[idx] - p[0] * X[:, 0] - p[1] * X[:, 1] - p[3]
        self.active.feed(X[:, 2], z, self.samples_seen - n + idx, self.sigma2)

    def _fit(self, X, y, ok, learn) -> None:
        if ok.any():
            resid = y[ok] - X[ok] @ self.p
            ms = float(np.mean(resid**2))
            a = min(1.0, ok.sum() * self.dt_s / SIGMA_MEMORY_S)
            self.sigma2 = ms if self.sigma2 is None else (1 - a) * self.sigma2 + a * ms
            self.rows_used += int(ok.sum())
        # held (not learning) samples forget nothing: the fit keeps its passive estimate
        self.D, self.d = rls_frame(self.D, self.d, X, y, ok.astype(float), self.lam,
                                   forget=learn)
        self._solve()

    def _solve(self) -> None:
        # p = (D / (sigma^2 kappa) + R_0)^-1 (d / (sigma^2 kappa) + R_0 p_0)
        s2k = (self.sigma2 if self.sigma2 is not None else 1.0) * self.kappa
        self.R = self.D / max(s2k, 1e-12) + self.R0
        self.p = np.linalg.solve(self.R, self.d / max(s2k, 1e-12) + self.r0)

    def estimate(self) -> TrackedImpedance:
        """The current estimate and its standard errors (``sqrt diag R^-1``).

        Rows reach the fit ``MARGIN_S`` after their sample (and in batches of
        ``PROCESS_EVERY``): the estimate lags the newest sample by that much.
        """
        cov = np.linalg.inv(self.R)
        se = np.zeros(len(PARAMS))
        se[self._cols] = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        p = self._prior_mean.copy()
        p[self._cols] = self.p
        return TrackedImpedance(
            t_s=self.samples_seen * self.dt_s, inertia_kg_m2=float(p[0]),
            damping_nm_s_per_rad=float(p[1]), stiffness_nm_per_rad=float(p[2]),
            offset_nm=float(p[3]), inertia_se_kg_m2=float(se[0]),
            damping_se_nm_s_per_rad=float(se[1]), stiffness_se_nm_per_rad=float(se[2]),
            rows_used=self.rows_used, samples_seen=self.samples_seen,
            moving_share=self.moving_seen / max(self.samples_seen, 1))


def track_impedance(theta_rad, tau_robot_nm, *, friction: FrictionParams,
                    prior: ImpedancePrior, dt_s: float = SAMPLE_TIME_S,
                    gravity: GravityParams | None = None, learn=None,
                    frame_samples: int = 20, forgetting_s: float = FORGETTING_S,
                    track_inertia: bool = False) -> dict[str, np.ndarray]:
    """Batch entry point: run the tracker over whole arrays, frame by frame.

    ``learn`` (bool array, optional) marks the samples the fit may learn from (passive
    phases). Returns arrays at the end of each frame: ``t_s`` and the
    :class:`TrackedImpedance` fields.
    """
    theta = np.asarray(theta_rad, dtype=float)
    tau = np.asarray(tau_robot_nm, dtype=float)
    trk = OnlineImpedanceTracker(friction, prior, dt_s=dt_s, gravity=gravity,
                                 forgetting_s=forgetting_s, track_inertia=track_inertia)
    out: dict[str, list] = {}
    for start in range(0, theta.size, frame_samples):
        stop = min(theta.size, start + frame_samples)
        lrn = True if learn is None else bool(np.all(np.asarray(learn)[start:stop]))
        est = trk.update(theta[start:stop], tau[start:stop], learn=lrn)
        for k, v in est.to_dict().items():
            out.setdefault(k, []).append(v)
    return {k: np.asarray(v) for k, v in out.items()}


#: An online fit is accepted as a profile version when its standard errors are below
#: these shares of the values and it has seen this many seconds of usable rows.
ACCEPT_RELATIVE_SE = {"damping_nm_s_per_rad": 0.10, "stiffness_nm_per_rad": 0.05}
ACCEPT_MIN_ROWS_S = 10.0


class SessionTracker:
    """The tracker over a therapy session, phase by phase (what the live worker keeps).

    ``update(theta_rad, tau_robot_nm, phase=label, passive=True)`` per frame: the fit
    learns only in passive phases (a voluntary torque is not the ankle's impedance);
    :meth:`phase_records` gives, per phase, the estimate at its end with its standard
    errors (to store), :meth:`accepted` the estimate if it is good enough to become a
    profile version (:func:`estimation.identify.profiles.online_profile`).

    ``track_active=True`` also tracks K through active phases with
    :class:`~estimation.identify.active.ActiveStiffnessFilter` (started from the passive
    fit; a phase's record then holds ``active``); :meth:`stiffness` is the K for the split.
    The passive fit and :meth:`accepted` never learn from active phases.
    """

    def __init__(self, friction: FrictionParams, prior: ImpedancePrior, *,
                 track_active: bool = False, **options):
        self.tracker = OnlineImpedanceTracker(friction, prior, **options)
        if track_active:
            self.tracker.active = ActiveStiffnessFilter(self.tracker.dt_s, self.tracker.kappa)
        self._records: dict[str, dict] = {}
        self._order: list[str] = []
        self.passive_phases: list[str] = []
        self.last: TrackedImpedance = self.tracker.estimate()

    def update(self, theta_rad, tau_robot_nm, *, phase: str, passive: bool
               ) -> TrackedImpedance:
        rows_before = self.tracker.rows_used
        act = self.tracker.active
        if act is not None and passive == act.running:
            if passive:
                act.stop()
            else:       # an active stretch starts from the passive fit, K and its band
                now = self.tracker.estimate()
                act.start(now.stiffness_nm_per_rad, now.stiffness_se_nm_per_rad,
                          self.tracker.samples_seen)
        est = self.tracker.update(theta_rad, tau_robot_nm, learn=passive)
        phase = str(phase)
        if phase not in self._records:
            self._order.append(phase)
            self._records[phase] = {"phase": phase, "passive": bool(passive),
                                    "t_start_s": est.t_s, "rows_used": 0}
        rec = self._records[phase]
        rec["rows_used"] += est.rows_used - rows_before
        rec.update({"t_end_s": est.t_s, "values": est.values(),
                    "uncertainties": est.uncertainties()})
        if act is not None and not passive:
            a = act.estimate(self.tracker.samples_seen)
            rec["active"] = {"stiffness_nm_per_rad": a.stiffness_nm_per_rad,
                             "stiffness_se_nm_per_rad": a.stiffness_se_nm_per_rad,
                             "voluntary_nm": a.voluntary_nm, "rows_used": a.rows_used,
                             "rows_held": a.rows_held, "latched": a.latched}
        if passive and rec["rows_used"] > 0 and phase not in self.passive_phases:
            self.passive_phases.append(phase)
        self.last = est
        return est

    def phase_records(self) -> list[dict]:
        """``[{phase, passive, t_start_s, t_end_s, rows_used, values, uncertainties}]``."""
        return [dict(self._records[p]) for p in self._order]

    def stiffness(self) -> tuple[float, float, str]:
        """``(K, se_K, source)`` for the passive/active split now: the active filter's in an
        active phase it tracks (``source`` ``"active"``), else the passive fit's (held
        through active phases without ``track_active``)."""
        act = self.tracker.active
        if act is not None and act.running:
            a: ActiveStiffness = act.estimate(self.tracker.samples_seen)
            return a.stiffness_nm_per_rad, a.stiffness_se_nm_per_rad, "active"
        return (self.last.stiffness_nm_per_rad, self.last.stiffness_se_nm_per_rad,
                "passive")

    def accepted(self) -> TrackedImpedance | None:
        """The current estimate if it is precise enough to store as a profile version."""
        est = self.last
        if self.tracker.rows_used * self.tracker.dt_s < ACCEPT_MIN_ROWS_S:
            return None
        v, se = est.values(), est.uncertainties()
        for name, limit in ACCEPT_RELATIVE_SE.items():
            if not (v[name] > 0 and se[name] <= limit * v[name]):
                return None
        return est
