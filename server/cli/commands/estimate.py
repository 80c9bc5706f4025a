"""``talus estimate``: run an estimator over a recording CSV and write the ankle torque."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from server.cli.commands import _common

EXAMPLE = ("talus estimate rec.csv --profile p.json --estimator kalman -o out.csv "
           "--param q_tau=0.002 --json")
#: Recordings longer than this get a progress bar on stderr.
PROGRESS_MIN_S = 5.0


def register(sub) -> None:
    p = _common.add_parser(sub, "estimate", "estimate the ankle torque over a recording CSV",
                           EXAMPLE)
    p.add_argument("recording", metavar="REC.csv", help="recording CSV (.csv or .csv.gz)")
    p.add_argument("--profile", required=True, metavar="P.json", help="profile JSON")
    p.add_argument("--estimator", default="kalman",
                   help="momentum, kalman (default) or kalman-momentum")
    p.add_argument("-o", "--output", required=True, metavar="OUT.csv",
                   help="where to write t_s, tau_ankle_nm, tau_passive_nm, tau_active_nm "
                        "(+ tau_ankle_std_nm), then the 95 %% interval tau_ankle_lo_nm, "
                        "tau_ankle_hi_nm, held (1: the joint is held by friction, the "
                        "torque known only to the band friction allows), the proven band "
                        "tau_ankle_min_nm, tau_ankle_max_nm and the split's "
                        "bands tau_passive_lo_nm ... tau_active_hi_nm")
    p.add_argument("--jitter-us", type=float, default=None, metavar="US",
                   help="how far a timestamp may stray from its sample slot (default a "
                        "quarter of the sample period: 125 us at 2 kHz); lost rows are "
                        "predicted across and marked in a lost_before column")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override an estimator parameter (repeatable), e.g. k_i=0.85")
    p.add_argument("--sample-rate-hz", type=float, default=2000.0,
                   help="the rate the recording must have (default 2000; 0 accepts any "
                        "uniform rate)")
    p.add_argument("--track-impedance", action="store_true",
                   help="split with the tracked stiffness instead of the profile's: K "
                        "tracked from the passive phases of the phase column (and through "
                        "active ones, held where not identifiable), its standard error in "
                        "the bands; off by default (docs/identification.md)")
    p.add_argument("--track-estimator", action="store_true",
                   help="retune the estimator's inertia and damping from the online "
                        "tracker (passive phases of the phase column) when its fit is "
                        "confident (se < 5 %% of the value, >= 1 s of moving passive rows); "
                        "each change in the --json output under estimator_retunes; off by "
                        "default (docs/identification.md)")
    p.add_argument("--use-observed", action="store_true",
                   help="where the profile check finds the robot off its profile, run the "
                        "estimator again on the friction and gravity it observed (their "
                        "standard errors in the intervals) instead of only widening the "
                        "intervals; off by default: it helped the Kalman filter with "
                        "friction off but not with gravity off (docs/identification.md)")
    p.add_argument("--conformal", action="store_true",
                   help="recalibrate the 95 %% interval online against the recording's load "
                        "cell (tau_ext_nm, or load_cell_v by eq. 4.1-4.2) by adaptive "
                        "conformal inference; while held it only widens "
                        "(docs/design.md, estimation/conformal.py)")
    p.add_argument("--nis-scale", action="store_true",
                   help="Kalman filters: scale the moving interval by sqrt(NIS / m), the "
                        "windowed normalized innovation squared; off by default (it "
                        "under-covers on the simulator, docs/reproduction)")
    p.add_argument("--json", action="store_true",
                   help="print a summary with per-phase metrics as JSON on stdout (with "
                        "the Kalman filters' NIS/NEES consistency and, with --conformal, "
                        "the recalibration's figures)")
    p.set_defaults(func=run)


def _clean(obj):
    """Replace non-finite floats with None so the JSON is strict."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from estimation.errors import ParameterError
    from estimation.estimators import estimate_batch, make_estimator, run_chunked
    from estimation.intervals import coverage, stiffness_se_nm_per_rad
    from estimation.metrics import phase_groups, summarize
    from estimation.model import passive_active_bands
    from sessions.recording_csv import fill_gaps, read_recording, sample_grid, write_csv_atomic

    rate = args.sample_rate_hz
    if not (math.isfinite(rate) and rate >= 0.0):
        raise ParameterError(f"--sample-rate-hz must be >= 0, got {rate!r}")
    params = _common_params(args)
    profile = _common.read_profile(args.profile)
    if args.jitter_us is not None and not (math.isfinite(args.jitter_us)
                                           and args.jitter_us > 0.0):
        raise ParameterError(f"--jitter-us must be > 0, got {args.jitter_us!r}")
    # lost rows and jittered timestamps: the estimators run on the full sample grid (lost
    # rows filled between their neighbours, predicted across as live) and the output keeps
    # one row per input row
    given = read_recording(args.recording, sample_rate_hz=rate or None, uniform=False)
    grid = sample_grid(given.t_s, rate or None,
                       None if args.jitter_us is None else args.jitter_us * 1e-6)
    rec, kept = fill_gaps(given, grid)
    dt_s = 1.0 / rate if rate else grid.dt_s
    for flag, on in (("--track-impedance", args.track_impedance),
                     ("--track-estimator", args.track_estimator)):
        if on and rec.phase is None:
            raise ParameterError(f"{flag} needs the recording's phase column "
                                 "(the passive phases are where K is learnt)")
    est = make_estimator(args.estimator, profile, dt_s, params)
    n = len(rec)
    retunes = None
    if args.track_estimator:
        from estimation.identify.tracked_estimator import tracked_estimate
        from estimation.identify.tracked_split import passive_mask
        trk = tracked_estimate(est, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm,
                               passive_mask(rec.phase, n), dt_s=dt_s,
                               t0_s=float(rec.t_s[0]) if n else 0.0)
        out, retunes = trk["output"], trk["changes"]
    elif n * dt_s > PROGRESS_MIN_S:
        from tqdm import tqdm
        with tqdm(total=n, file=sys.stderr, unit="sample", unit_scale=True,
                  desc=f"{args.estimator}", leave=False) as bar:
            def progress(done: int, total: int) -> None:
                bar.update(done - bar.n)
            out = run_chunked(est, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm,
                              progress, chunk=1 << 16)
    else:
        out = estimate_batch(args.estimator, profile, rec.theta_rad, rec.theta_dot_rad_s,
                             rec.tau_robot_nm, dt_s, params)
    # does the robot still fit its profile? Where it does not, the intervals widen by what
    # the check measured (the estimator itself keeps the profile)
    checked = _profile_check(profile, rec, dt_s)
    used = None
    if args.use_observed and not checked.ok and not args.track_estimator:
        from estimation.profile_check import observed
        used = observed(profile, checked)
        est = make_estimator(args.estimator, used, dt_s, params)
        out = estimate_batch(args.estimator, used, rec.theta_rad, rec.theta_dot_rad_s,
                             rec.tau_robot_nm, dt_s, params)
    elif not checked.ok and "tau_ankle_raw_nm" in out.extra and not args.track_estimator:
        out = _widen(out, profile, checked, rec, dt_s)
    if grid.gaps:
        out = out.take(kept)
        rec = given
        n = len(rec)
    online = _online_intervals(args, out, rec, dt_s)
    tau_ankle = out.tau_ankle_nm + 0.0   # no "-0" in the CSV
    k_split, se_split = profile.stiffness_nm_per_rad, stiffness_se_nm_per_rad(profile)
    tracked = None
    if args.track_impedance:
        from estimation.identify.tracked_split import passive_mask, tracked_stiffness
        tracked = tracked_stiffness(rec.theta_rad, rec.tau_robot_nm,
                                    passive_mask(rec.phase, n), profile, dt_s=dt_s)
        k_split = tracked["stiffness_nm_per_rad"]
        se_split = tracked["stiffness_se_nm_per_rad"]
        # the impedance the tracker ended with, judged against the profile's
        from estimation.profile_check import with_impedance
        checked = with_impedance(checked, profile, {
            "stiffness_nm_per_rad": float(k_split[-1]),
            "stiffness_se_nm_per_rad": float(se_split[-1])})
    bands = passive_active_bands(tau_ankle, out.tau_ankle_lo_nm, out.tau_ankle_hi_nm,
                                 rec.theta_rad, k_split, se_split)
    passive, active = bands["tau_passive_nm"] + 0.0, bands["tau_active_nm"]
    held = out.held
    columns = {"t_s": rec.t_s, "tau_ankle_nm": tau_ankle,
               "tau_passive_nm": passive, "tau_active_nm": active}
    if est.has_std:
        columns["tau_ankle_std_nm"] = out.tau_ankle_std_nm
    columns.update({"tau_ankle_lo_nm": out.tau_ankle_lo_nm + 0.0,
                    "tau_ankle_hi_nm": out.tau_ankle_hi_nm + 0.0,
                    "held": held.astype(np.int64)})
    if out.tau_ankle_min_nm is not None:
        # the proven band (what the data prove while held, the interval while moving),
        # never narrower than the interval a load cell or the NIS may have widened
        from server.live.frames.intervals_adapter import outer_band
        mn, mx = outer_band(out.tau_ankle_min_nm, out.tau_ankle_lo_nm, out.tau_ankle_hi_nm,
                            out.tau_ankle_max_nm)
        columns["tau_ankle_min_nm"] = mn + 0.0
        columns["tau_ankle_max_nm"] = mx + 0.0
    columns.update({k: bands[k] + 0.0 for k in ("tau_passive_lo_nm", "tau_passive_hi_nm",
                                                 "tau_active_lo_nm", "tau_active_hi_nm")})
    if grid.gaps:
        lost = np.zeros(n, dtype=np.int64)
        for row, missing in grid.gaps:
            lost[row] = missing
        columns["lost_before"] = lost
    if tracked is not None:
        columns["stiffness_nm_per_rad"] = tracked["stiffness_nm_per_rad"]
        columns["stiffness_se_nm_per_rad"] = tracked["stiffness_se_nm_per_rad"]
    try:
        write_csv_atomic(args.output, columns)
    except OSError as exc:
        print(f"talus estimate: error: cannot write {os.fspath(args.output)!r}: "
              f"{exc.strerror}", file=sys.stderr)
        return 1
    print(f"talus estimate: wrote {os.fspath(args.output)} ({n} samples, {args.estimator})",
          file=sys.stderr)
    if args.json:
        summary = summarize(rec.t_s, rec.theta_rad, rec.tau_robot_nm, tau_ankle,
                            passive, active, rec.tau_ext_nm, rec.phase)
        # the share of time the torque was observable (the joint not held by friction)
        # and, with a load cell, how often the 95 % interval held the measured torque
        ext = None if rec.tau_ext_nm is None else np.asarray(rec.tau_ext_nm, dtype=float)

        def interval_metrics(idx) -> dict:
            cov = None
            if ext is not None and idx.size and np.isfinite(ext[idx]).all():
                cov = coverage(out.tau_ankle_lo_nm[idx], out.tau_ankle_hi_nm[idx], ext[idx])
            return {"observable_share": float(1.0 - np.mean(held[idx])) if idx.size
                    else None, "interval_coverage": cov}

        summary["overall"].update(interval_metrics(np.arange(n)))
        for entry, (_, idx) in zip(summary["phases"], phase_groups(rec.phase, n),
                                   strict=True):
            entry.update(interval_metrics(idx))
        report = {"estimator": args.estimator, "params": est.params,
                  "recording": os.fspath(args.recording), "profile": os.fspath(args.profile),
                  "output": os.fspath(args.output), "columns": list(columns),
                  "sample_rate_hz": 1.0 / dt_s, "timing": _timing(grid),
                  "profile_check": checked.to_dict(), **summary}
        if tracked is not None:
            report["tracked_impedance"] = tracked["phase_records"]
        if retunes is not None:
            report["estimator_retunes"] = retunes
        if used is not None:
            # the values the estimator ran on instead of the profile's
            report["profile_used"] = {
                "friction.static_nm": used.friction.static_nm,
                "friction.coulomb_nm": used.friction.coulomb_nm,
                "gravity.com_distance_m": used.gravity.com_distance_m}
        report.update(online)
        print(json.dumps(_clean(report), indent=1, allow_nan=False))
    return 0


def _profile_check(profile, rec, dt_s: float):
    """The profile check of the recording (:mod:`estimation.profile_check`): where the ankle
    torque is known, a load cell or the passive phases' ``-K theta``."""
    from estimation.profile_check import check, known_torque
    known = known_torque(len(rec), rec.theta_rad, rec.phase, rec.tau_ext_nm,
                         profile.stiffness_nm_per_rad)
    result = check(profile, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm, known, dt_s)
    if not result.ok:
        print(f"talus estimate: profile check: {result.summary()}", file=sys.stderr)
    return result


def _widen(out, profile, checked, rec, dt_s: float):
    """The intervals again, from the profile widened by what the check measured."""
    from estimation.intervals import intervals_batch
    from estimation.profile_check import widened
    iv = intervals_batch(widened(profile, checked), rec.theta_rad, rec.theta_dot_rad_s,
                         rec.tau_robot_nm, out.extra["tau_ankle_raw_nm"], dt_s)
    out.tau_ankle_nm, out.tau_ankle_lo_nm, out.tau_ankle_hi_nm = (
        iv.tau_ankle_nm, iv.tau_ankle_lo_nm, iv.tau_ankle_hi_nm)
    out.held, out.tau_ankle_min_nm, out.tau_ankle_max_nm = (
        iv.held, iv.tau_ankle_min_nm, iv.tau_ankle_max_nm)
    return out


def _timing(grid) -> dict:
    """The recording's sample grid as the summary reports it."""
    longest = max((m for _, m in grid.gaps), default=0)
    return {"lost_rows": grid.missing, "gaps": len(grid.gaps),
            "longest_gap_s": longest * grid.dt_s, "max_jitter_us": grid.max_jitter_s * 1e6,
            "jitter_tolerance_us": grid.jitter_tolerance_s * 1e6,
            "measured_rate_hz": 1.0 / grid.dt_s}


def _online_intervals(args: argparse.Namespace, out, rec, dt_s: float) -> dict:
    """``--nis-scale`` and ``--conformal`` on ``out``'s interval (in place); the JSON
    summary's ``consistency`` (Kalman filters) and ``conformal`` entries."""
    import numpy as np

    from estimation.conformal import ConformalRecalibrator, aci_bound, load_cell_truth
    from estimation.consistency import NisScaler, run_consistency
    from estimation.errors import ParameterError
    from estimation.intervals import coverage

    truth = load_cell_truth(rec.tau_ext_nm, rec.extra.get("load_cell_v"))
    report: dict = {}
    consistency = run_consistency(args.estimator, out, truth, dt_s)
    if consistency is not None:
        report["consistency"] = consistency
    if args.nis_scale:
        if consistency is None:
            raise ParameterError(f"--nis-scale needs a Kalman filter (kalman, "
                                 f"kalman-momentum), not {args.estimator!r}")
        out.tau_ankle_lo_nm, out.tau_ankle_hi_nm, _ = NisScaler(args.estimator, dt_s).process(
            out.tau_ankle_nm, out.tau_ankle_lo_nm, out.tau_ankle_hi_nm, out.held,
            out.extra["nis"])
    if args.conformal:
        if truth is None:
            raise ParameterError("--conformal needs a load-cell torque in the recording "
                                 "(a tau_ext_nm or load_cell_v column with values)")
        base_lo, base_hi = out.tau_ankle_lo_nm, out.tau_ankle_hi_nm
        rc = ConformalRecalibrator(dt_s)
        r = rc.process(out.tau_ankle_nm, base_lo, base_hi, out.held, truth)
        out.tau_ankle_lo_nm, out.tau_ankle_hi_nm = r.tau_ankle_lo_nm, r.tau_ankle_hi_nm
        ok = np.isfinite(truth)
        moving = ok & ~out.held
        report["conformal"] = {
            **rc.params, "samples_with_truth": int(ok.sum()),
            "coverage_before": coverage(base_lo[ok], base_hi[ok], truth[ok]),
            "coverage_after": coverage(r.tau_ankle_lo_nm[ok], r.tau_ankle_hi_nm[ok],
                                       truth[ok]),
            "coverage_moving_after": coverage(r.tau_ankle_lo_nm[moving],
                                              r.tau_ankle_hi_nm[moving], truth[moving]),
            "mean_err_moving": float(np.mean(r.err[moving])) if moving.any() else None,
            "bound_moving": aci_bound(rc.params["alpha"], rc.params["gamma"],
                                      int(moving.sum())),
            "alpha_t_final": {"moving": rc.alpha_t[0], "held": rc.alpha_t[1]}}
    return report


def _common_params(args: argparse.Namespace) -> dict:
    from estimation.estimators import parse_param_overrides
    return parse_param_overrides(args.param, args.estimator)
