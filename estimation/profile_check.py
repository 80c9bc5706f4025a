"""Does the robot still match its profile? A check from the data every session already has.

Where the ankle torque is known (a load cell; or, in a passive phase, the profile's own
impedance ``-K theta``), the motion equation (eq. 3.6) leaves one unknown, the friction and
the gravity torque the profile claims. The torque they must balance::

    A = tau_robot + tau_known - tau_G(theta) - B theta_d - I theta_dd

(``tau_G`` the profile's) measures them:

- **static friction, both directions.** At every break-away (a hold of at least 20 ms left,
  confirmed by the averaged velocity passing half the stick velocity the same way within
  20 ms) the friction was at its limit in the direction ``d`` of motion, so ``d A`` over the
  last held samples is the static friction that way;
- **Coulomb friction while moving** (speed above twice the stick velocity, 20 ms after a
  hold): ``d A = tau_c + tau_v |theta_d|`` fitted in each direction;
- **a constant torque the profile misses**: half the difference of the two directions. A
  gravity torque off by ``dG`` shifts every balance by ``dG`` (``A = d tau_s + dG``), and so
  does friction stronger one way than the other: over the few degrees of a session both
  look the same (``cos theta`` barely changes), so the finding names gravity, the usual
  cause (a centre of mass taken from the wrong table), and says the robot check's gravity
  sweep over the whole range tells the two apart.

A finding is raised where the observed value differs from the profile's by more than three
standard errors *and* by more than the value's own stated uncertainty (the profile's
``provenance.uncertainties``, else :data:`estimation.intervals.DEFAULT_RELATIVE_SE` of the
value). The subject's impedance is the online tracker's to follow (:func:`with_impedance`
judges what it tracked the same way). :func:`check` returns a :class:`ProfileCheck`;
``to_dict`` is the ``profile_check`` object of ``talus estimate --json`` and of a session's metrics.
:func:`widened` gives the profile whose uncertainties hold what the check measured, so that
the intervals widen until the profile is fixed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import lfilter

from estimation.errors import ProfileError
from estimation.intervals import stated_se as _stated_se
from estimation.model import G_M_S2, SAMPLE_TIME_S, gravity_torque_nm
from estimation.profile import Profile

#: Standard errors a difference must exceed to be a finding.
Z_FINDING = 3.0
#: A torque difference smaller than this is no finding, whatever its standard error: it is
#: within the sensors' biases and changes no estimate a therapist reads (N m).
MIN_DIFFERENCE_NM = 0.1
#: Break-aways needed in each direction before static friction is judged.
MIN_EVENTS = 2
#: Moving samples needed in each direction before Coulomb friction is judged.
MIN_MOVING = 400
#: The averages of the checks (s): the held test's velocity, the balance at a break-away.
HOLD_FILTER_S = 0.005
BALANCE_FILTER_S = 0.002
HELD_FILTER_S = 0.01
#: A hold shorter than this ends in no break-away; one must be confirmed within this.
MIN_REST_S = 0.02
CONFIRM_S = 0.02
#: Samples this long after a hold are not yet "moving" for the Coulomb fit.
SETTLE_S = 0.02


@dataclass
class Finding:
    """One parameter the data say is off: the profile JSON's path, both values, the
    standard error of the observed one, the direction (friction one way only) and advice."""

    parameter: str
    profile: float
    observed: float
    se: float
    direction: str | None
    advice: str

    def to_dict(self) -> dict[str, Any]:
        return {"parameter": self.parameter, "profile": self.profile,
                "observed": self.observed, "se": self.se, "direction": self.direction,
                "advice": self.advice}


@dataclass
class ProfileCheck:
    """``ok`` (no finding), the findings and every measurement behind them."""

    ok: bool
    findings: list[Finding] = field(default_factory=list)
    measured: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "findings": [f.to_dict() for f in self.findings],
                "measured": _finite(self.measured)}

    def summary(self) -> str:
        """One line a therapist reads ("robot friction 25 % above its profile: ...")."""
        if self.ok:
            return "the robot and subject fit their profile"
        return "; ".join(f.advice for f in self.findings)


def _finite(obj):
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _ema(x: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    a = 1.0 - math.exp(-dt_s / tau_s)
    y, _ = lfilter([a], [1.0, a - 1.0], x, zi=[(1.0 - a) * x[0]])
    return y


def known_torque(n: int, theta_rad, phase=None, tau_ext_nm=None,
                 stiffness_nm_per_rad: float = 0.0) -> np.ndarray:
    """The ankle torque where it is known (NaN elsewhere): the load cell where it has a
    value, else ``-K theta`` in the phases named ``passive``."""
    known = np.full(n, np.nan)
    if phase is not None:
        passive = np.array([str(p).strip().lower() == "passive" for p in phase], dtype=bool)
        known[passive] = -stiffness_nm_per_rad * np.asarray(theta_rad, dtype=float)[passive]
    if tau_ext_nm is not None:
        ext = np.asarray(tau_ext_nm, dtype=float)
        known = np.where(np.isfinite(ext), ext, known)
    return known


def _mean_se(values: list[float]) -> tuple[float, float, int]:
    n = len(values)
    if n == 0:
        return math.nan, math.nan, 0
    v = np.asarray(values)
    se = float(np.std(v, ddof=1) / math.sqrt(n)) if n > 1 else math.inf
    return float(np.mean(v)), se, n


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """``y = a + b x`` by least squares: ``a``, its standard error, ``b``."""
    if x.size < 3:
        return math.nan, math.nan, math.nan
    X = np.column_stack([np.ones_like(x), x])
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ coef
    dof = max(x.size - 2, 1)
    s2 = float(r @ r) / dof
    try:
        cov = s2 * np.linalg.inv(X.T @ X)
    except np.linalg.LinAlgError:
        return float(coef[0]), math.inf, float(coef[1])
    # the residuals are correlated over the averages (about 20 samples): fewer independent
    # samples than rows
    return float(coef[0]), float(math.sqrt(cov[0, 0] * 20.0)), float(coef[1])


def check(profile: Profile, theta_rad, theta_dot_rad_s, tau_robot_nm, known_nm,
          dt_s: float = SAMPLE_TIME_S) -> ProfileCheck:
    """The profile check over whole arrays; ``known_nm`` from :func:`known_torque`."""
    theta = np.asarray(theta_rad, dtype=float)
    w = np.asarray(theta_dot_rad_s, dtype=float)
    tau_r = np.asarray(tau_robot_nm, dtype=float)
    known = np.asarray(known_nm, dtype=float)
    n = theta.size
    f = profile.friction
    measured: dict[str, Any] = {"samples_with_known_torque": int(np.isfinite(known).sum())}
    if n < 10 or f.static_nm <= 0.0 or not np.isfinite(known).any():
        measured["reason"] = ("no friction in the profile" if f.static_nm <= 0.0 else
                              "no sample where the ankle torque is known (a load cell, or "
                              "a passive phase)") if n >= 10 else "too few samples"
        return ProfileCheck(True, [], measured)
    delta = f.stick_velocity_rad_s
    acc = np.r_[0.0, np.diff(w)] / dt_s
    tau_g = gravity_torque_nm(theta, profile.gravity)
    balance = tau_r + np.nan_to_num(known) - tau_g - profile.damping_nm_s_per_rad * w \
        - profile.inertia_kg_m2 * acc
    bal = _ema(balance, BALANCE_FILTER_S, dt_s)
    vf = _ema(w, HOLD_FILTER_S, dt_s)
    held = (np.abs(w) <= delta) & (np.abs(vf) <= delta)
    # at a break-away the joint already slips and accelerates inside the stick band: its
    # inertial torque from the twice-averaged velocity (the differentiated one is noise)
    vf2 = _ema(vf, HOLD_FILTER_S, dt_s)
    acc_s = np.r_[0.0, np.diff(vf2)] / dt_s
    bal_evt = _ema(tau_r + np.nan_to_num(known) - tau_g - profile.damping_nm_s_per_rad * vf
                   - profile.inertia_kg_m2 * acc_s, BALANCE_FILTER_S, dt_s)
    # truly at rest theta_d and theta_dd are zero but for the sensors' noise: the held
    # balance leaves them out, averaged longer
    still = tau_r + np.nan_to_num(known) - tau_g
    bal_held = _ema(still, HELD_FILTER_S, dt_s)
    rest = held & (np.abs(vf) <= 0.25 * delta)
    ok_known = np.isfinite(known)
    # --- break-aways: the last held sample of every hold long enough, confirmed
    static = {1: [], -1: []}
    edges = np.flatnonzero(held[:-1] & ~held[1:]) + 1          # first moving sample
    starts = np.flatnonzero(~held[:-1] & held[1:]) + 1
    min_rest = int(round(MIN_REST_S / dt_s))
    confirm = int(round(CONFIRM_S / dt_s))
    for j in edges:
        k = np.searchsorted(starts, j) - 1
        start = starts[k] if k >= 0 else (0 if held[0] else j)
        if j - start < min_rest or not ok_known[j - 1]:
            continue
        d = 1 if w[j] > 0.0 else -1
        seg = vf[j:j + confirm] * d
        if seg.size and seg.max() > 0.5 * delta:
            static[d].append(float(d * bal_evt[j - 1]))
    # --- Coulomb friction while moving, each direction
    settle = int(round(SETTLE_S / dt_s))
    idx = np.arange(n)
    last_held = np.maximum.accumulate(np.where(held, idx, -n))   # samples since the last hold
    since = idx - last_held
    moving = ~held & (np.abs(w) > 2.0 * delta) & (since > settle) & ok_known
    coulomb = {}
    for d in (1, -1):
        m = moving & (np.sign(w) == d)
        if m.sum() >= MIN_MOVING:
            coulomb[d] = _line(np.abs(w[m]), d * bal[m])
    # --- while held the friction balances A: its largest |A| each way bounds the static
    # friction from below (a stiffer contact that the joint never broke shows here); the
    # bound's error is the balance's noise (second differences of the averaged balance)
    hk = rest & ok_known
    d2 = np.diff(still[hk], 2) if hk.sum() > 3 else np.zeros(1)
    # (white noise through the average: variance a / (2 - a) of the sample's)
    a = 1.0 - math.exp(-dt_s / HELD_FILTER_S)
    noise = float(np.sqrt(np.mean(d2 * d2) / 6.0 * a / (2.0 - a))) if d2.size else math.nan
    bound = {}
    for d in (1, -1):
        vals = d * bal_held[hk]
        bound[d] = float(vals.max()) if vals.size else math.nan
    measured["held_bound_nm"] = {"+": bound[1], "-": bound[-1], "noise": noise}
    measured["static_events"] = {"+": len(static[1]), "-": len(static[-1])}
    findings: list[Finding] = []
    # static friction, the mean of both directions
    sp, sp_se, np_ = _mean_se(static[1])
    sn, sn_se, nn = _mean_se(static[-1])
    # each way: the break-aways' mean, or the held bound where it is higher (beyond noise)
    floor_se = max(noise, 0.01) if math.isfinite(noise) else 0.05
    for d in (1, -1):
        b = bound[d]
        mean, n_ev = (sp, np_) if d == 1 else (sn, nn)
        if math.isfinite(b) and (n_ev < MIN_EVENTS or b > mean + Z_FINDING * floor_se):
            if d == 1:
                sp, sp_se, np_ = b, floor_se, MIN_EVENTS
            else:
                sn, sn_se, nn = b, floor_se, MIN_EVENTS
    measured["static_nm"] = {"+": sp, "-": sn, "se+": sp_se, "se-": sn_se}
    offsets = []
    if np_ >= MIN_EVENTS and nn >= MIN_EVENTS:
        obs = 0.5 * (sp + sn)
        se = 0.5 * math.hypot(sp_se, sn_se)
        _judge(findings, "friction.static_nm", f.static_nm, obs, se,
               _stated_se(profile, "friction.static_nm", f.static_nm), None,
               "static friction")
        offsets.append((0.5 * (sp - sn), se))
    # (one direction alone cannot tell its friction from a constant torque: no judgement)
    if 1 in coulomb and -1 in coulomb:
        cp, cp_se, _ = coulomb[1]
        cn, cn_se, _ = coulomb[-1]
        obs = 0.5 * (cp + cn)
        se = 0.5 * math.hypot(cp_se, cn_se)
        measured["coulomb_nm"] = {"+": cp, "-": cn, "se+": cp_se, "se-": cn_se}
        _judge(findings, "friction.coulomb_nm", f.coulomb_nm, obs, se,
               _stated_se(profile, "friction.coulomb_nm", f.coulomb_nm), None,
               "Coulomb friction")
        offsets.append((0.5 * (cp - cn), se))
    # a constant torque the profile misses: the directions' half-difference
    if offsets:
        wts = [1.0 / max(s, 1e-9) ** 2 for _, s in offsets]
        off = sum(o * q for (o, _), q in zip(offsets, wts, strict=True)) / sum(wts)
        off_se = 1.0 / math.sqrt(sum(wts))
        g = profile.gravity
        mg = g.mass_kg * G_M_S2 * float(np.mean(np.cos(theta)))
        measured["offset_nm"] = {"value": off, "se": off_se}
        stated = max(_stated_se(profile, "gravity.com_distance_m", g.com_distance_m) * mg,
                     MIN_DIFFERENCE_NM)
        if mg > 0.0 and abs(off) > Z_FINDING * off_se and abs(off) > stated:
            l_obs = g.com_distance_m + off / mg
            findings.append(Finding(
                "gravity.com_distance_m", g.com_distance_m, l_obs, off_se / mg, None,
                f"a constant torque of {off:+.2f} N m the profile does not have: the gravity "
                f"torque is off (centre of mass {l_obs:.4f} m, not {g.com_distance_m:.4f} m) "
                f"or the friction is stronger one way than the other; run the robot check "
                f"(its gravity sweep tells them apart)"))
    measured["findings"] = len(findings)
    return ProfileCheck(not findings, findings, measured)


#: The subject's impedance the online tracker follows, and what a finding says to do.
IMPEDANCE = {"stiffness_nm_per_rad": ("stiffness", "N m/rad"),
             "damping_nm_s_per_rad": ("damping", "N m s/rad")}


def with_impedance(result: ProfileCheck, profile: Profile, tracked: dict[str, Any] | None
                   ) -> ProfileCheck:
    """``result`` with the tracked impedance judged too: ``tracked`` holds the online
    tracker's values and standard errors (``stiffness_nm_per_rad``,
    ``stiffness_se_nm_per_rad``, ...; :mod:`estimation.identify.online`), None without."""
    if not tracked:
        return result
    findings = list(result.findings)
    for key, (what, unit) in IMPEDANCE.items():
        value = tracked.get(key)
        se = tracked.get(key.replace("_nm", "_se_nm", 1))
        prof = float(getattr(profile, key))
        if not (isinstance(value, (int, float)) and isinstance(se, (int, float))) or se <= 0:
            continue
        diff = value - prof
        stated = _stated_se(profile, key, prof)
        if abs(diff) > Z_FINDING * se and abs(diff) > stated and prof > 0:
            findings.append(Finding(
                key, prof, float(value), float(se), None,
                f"subject's {what} {abs(100 * diff / prof):.0f} % "
                f"{'above' if diff > 0 else 'below'} the profile ({value:.3g} against "
                f"{prof:.3g} {unit}): identify the subject again"))
    measured = {**result.measured, "tracked_impedance": {
        k: tracked.get(k) for k in IMPEDANCE}}
    return ProfileCheck(not findings, findings, measured)


def _judge(findings: list[Finding], path: str, profile_value: float, observed: float,
           se: float, stated: float, direction: str | None, what: str) -> None:
    diff = observed - profile_value
    if not (math.isfinite(diff) and math.isfinite(se)):
        return
    if abs(diff) > Z_FINDING * se and abs(diff) > max(stated, MIN_DIFFERENCE_NM):
        pct = 100.0 * diff / profile_value if profile_value else math.inf
        way = {"+": " in dorsiflexion", "-": " in plantarflexion", None: ""}[direction]
        findings.append(Finding(
            path, profile_value, observed, se, direction,
            f"robot {what}{way} {abs(pct):.0f} % {'above' if diff > 0 else 'below'} its "
            f"profile ({observed:.2f} against {profile_value:.2f} N m): run the robot check"))


#: A constant torque the check measured moves the band by itself, and widens it by this share
#: of itself (the measurement's own spread over the session).
SHIFT_MARGIN = 0.25


def widened(profile: Profile, result: ProfileCheck) -> Profile:
    """The profile the intervals use while the check says the robot does not fit it: the
    friction band as wide as the friction measured (never narrower than the profile's); a
    constant torque the profile misses moves the band by itself (a gravity error and a
    friction stronger one way allow the same band) and widens it by :data:`SHIFT_MARGIN` of
    itself; the uncertainties at least the measured differences. Where the move cannot be
    written as a plausible centre of mass (a profile far from the robot: a light foot-plate
    and a large torque), the band is widened by the whole torque instead. The estimator
    itself keeps the profile."""
    if result.ok:
        return profile
    try:
        return _widened(profile, result, shift=True)
    except ProfileError:
        return _widened(profile, result, shift=False)


def _widened(profile: Profile, result: ProfileCheck, *, shift: bool) -> Profile:
    """:func:`widened`, the constant torque as a move of the band (``shift``) or as its
    widening; raises :class:`ProfileError` where the profile cannot hold the move."""
    f = profile.friction
    static, coulomb = f.static_nm, f.coulomb_nm
    com = profile.gravity.com_distance_m
    unc = _uncertainties(profile)
    for fd in result.findings:
        diff = abs(fd.observed - fd.profile)
        if fd.parameter == "friction.static_nm":
            static = max(static, fd.observed)
            coulomb = max(coulomb, coulomb * fd.observed / fd.profile) if fd.profile else coulomb
        elif fd.parameter == "friction.coulomb_nm":
            coulomb = max(coulomb, fd.observed)
        elif fd.parameter == "gravity.com_distance_m":
            # a constant torque shifts the band: as a gravity error or as a friction stronger
            # one way, the band the data allow is the same, [c + o - tau_s, c + o + tau_s]
            off = abs(result.measured.get("offset_nm", {}).get("value") or 0.0)
            share = SHIFT_MARGIN if shift else 1.0
            static += share * off
            coulomb += share * off
            if shift:
                com = fd.observed
            _at_least(unc, profile, fd, 2.0 * fd.se)
            continue
        _at_least(unc, profile, fd, diff + fd.se)
    return _with(profile, static, coulomb, com, unc)


def _uncertainties(profile: Profile) -> dict[str, float]:
    return dict((profile.provenance or {}).get("uncertainties", {}) or {})


def _at_least(unc: dict[str, float], profile: Profile, fd: Finding, value: float) -> None:
    """``unc[fd.parameter]``: at least ``value``, never below what the profile states."""
    base = float(unc.get(fd.parameter, _stated_se(profile, fd.parameter, fd.profile)))
    unc[fd.parameter] = max(base, value)


def _with(profile: Profile, static: float, coulomb: float, com: float,
          unc: dict[str, float]) -> Profile:
    """``profile`` with these friction levels (Coulomb never above static), centre of mass
    and uncertainties; raises :class:`ProfileError` where they make no valid profile."""
    prov = {**(profile.provenance or {}), "uncertainties": unc}
    return profile.with_changes(
        friction={**profile.friction.to_dict(), "static_nm": static,
                  "coulomb_nm": min(coulomb, static)},
        gravity={**profile.gravity.to_dict(), "com_distance_m": com}, provenance=prov)


def observed(profile: Profile, result: ProfileCheck) -> Profile:
    """The profile with what the check observed in place of what it names: the static and
    Coulomb friction (the Coulomb level scaled with the static one where only that was
    judged), the centre of mass a constant torque implies; the uncertainties those values'
    standard errors (at least the profile's own). The estimator may run on it
    (``talus estimate --use-observed``, off by default: docs/identification.md says where it
    helps and where not). The profile itself where the check found nothing, or where the
    observed values make no valid profile."""
    if result.ok:
        return profile
    static, coulomb = profile.friction.static_nm, profile.friction.coulomb_nm
    com = profile.gravity.com_distance_m
    unc = _uncertainties(profile)
    names = {fd.parameter: fd for fd in result.findings}
    if "friction.static_nm" in names:
        fd = names["friction.static_nm"]
        static = fd.observed
        if "friction.coulomb_nm" not in names and fd.profile > 0:
            coulomb = coulomb * fd.observed / fd.profile
    if "friction.coulomb_nm" in names:
        coulomb = names["friction.coulomb_nm"].observed
    if "gravity.com_distance_m" in names:
        com = names["gravity.com_distance_m"].observed
    for fd in result.findings:
        if fd.parameter in ("friction.static_nm", "friction.coulomb_nm",
                            "gravity.com_distance_m"):
            _at_least(unc, profile, fd, 2.0 * fd.se)
    try:
        return _with(profile, static, coulomb, com, unc)
    except ProfileError:
        return profile
