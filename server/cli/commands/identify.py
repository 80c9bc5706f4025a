"""``talus identify``: friction, impedance and gravity profiles from recordings (chapter 3).

::

    talus identify friction ramp.csv [--inertia I | --profile P.json] -o robot.json
    talus identify impedance run.csv --kv 5 --bv 0 -o subject.json --plot bode.png
    talus identify impedance run.csv --kv 5 --profile robot.json -o subject.json  # friction-aware
    talus identify gravity --body-mass-kg 68 --foot-length-m 0.253 --profile subject.json
    talus identify combine --robot robot.json --subject subject.json -o profile.json
    talus identify bench

Each writes a profile JSON (``-o``) with provenance (recording path and SHA-256, date,
method, fit quality, uncertainties), a plot (``--plot FILE.png``) and, with ``--json``,
prints the identified values under the profile's field names with their standard errors.
A recording that cannot support the fit is refused (exit 2) with the reason.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from server.cli.commands import _common

EXAMPLE = ("talus identify impedance run.csv --kv 5 --bv 0 -o subject.json --plot bode.png "
           "--json")


def register(sub) -> None:
    parser = _common.add_parser(sub, "identify", "identify friction, impedance and gravity "
                                "(thesis chapter 3) into parameter profiles", EXAMPLE)
    kinds = parser.add_subparsers(dest="what", metavar="WHAT")
    parser.set_defaults(func=_no_kind, _parser=parser)

    def common(p: argparse.ArgumentParser, plot: bool = True) -> None:
        p.add_argument("-o", "--output", metavar="OUT.json", help="write the profile JSON here")
        if plot:
            p.add_argument("--plot", metavar="FILE.png", help="write a PNG figure here")
        p.add_argument("--json", action="store_true",
                       help="print the identified values and their uncertainties as JSON")
        p.add_argument("--quiet", action="store_true", help="no progress on stderr")

    f = _common.add_parser(kinds, "friction", "friction from an open-loop torque ramp "
                           "(eq. 3.8-3.11), eq. 3.10's inertia bias corrected",
                           "talus identify friction ramp.csv --inertia 0.0281 -o robot.json")
    f.add_argument("recording", help="recording CSV (.csv or .csv.gz) of a torque ramp")
    g = f.add_mutually_exclusive_group()
    g.add_argument("--inertia", type=float, metavar="KG_M2",
                   help="inertia for the lag correction (default: fitted from the ODE)")
    g.add_argument("--profile", metavar="P.json",
                   help="profile to take the inertia from; the output is this profile "
                        "with its friction replaced")
    f.add_argument("--gravity", action="store_true",
                   help="subtract the --profile's gravity torque (eq. 3.15) from the "
                        "robot's: for a ramp run with a load on the joint (uses the ODE fit)")
    f.add_argument("--method", choices=("asymptote", "ode"), default="asymptote",
                   help="asymptote: eq. 3.9-3.10 corrected for inertia (default); ode: "
                        "least squares of the full ODE in integral form")
    f.add_argument("--stick-velocity", type=float, metavar="RAD_S",
                   help="fix the stick velocity delta (default: 5 sigma of the velocity "
                        "noise at rest)")
    common(f)
    f.set_defaults(func=run_friction)

    i = _common.add_parser(kinds, "impedance", "inertia, damping and stiffness from a "
                           "perturbation run (eq. 3.12-3.14)",
                           "talus identify impedance run.csv --kv 5 --bv 0 -o subject.json")
    i.add_argument("recording", help="recording CSV of the perturbation run")
    i.add_argument("--kv", type=float, required=True, help="controller K_v (N m/rad)")
    i.add_argument("--bv", type=float, default=0.0, help="controller B_v (N m s/rad)")
    i.add_argument("--profile", metavar="P.json",
                   help="base profile (its gravity and friction are kept; its gravity's "
                        "stiffness about the mean angle is taken off K)")
    i.add_argument("--max-frequency-hz", type=float, default=6.0,
                   help="top of the fitted band (thesis: 6 Hz)")
    i.add_argument("--segment-s", type=float, default=None,
                   help="Welch segment length, frequency resolution 1/segment (default: "
                        "2/9 of the run, within 4-8 s)")
    i.add_argument("--min-coherence", type=float, default=0.5,
                   help="bins below this coherence are left out of the fit")
    i.add_argument("--method", choices=("auto", "time-domain", "joint", "frequency",
                                        "plain"), default="auto",
                   help="auto (default): the friction-aware fit when --profile holds "
                        "friction (its Coulomb level checked against a joint fit), else "
                        "the plain fit; time-domain / joint / frequency: the friction-aware "
                        "fit with the profile's Coulomb level / with it fitted / as H1 of "
                        "the friction-compensated torque (need --profile with friction); "
                        "plain: eq. 3.14 as if there were no friction")
    i.add_argument("--bode-json", metavar="FILE.json",
                   help="write the Bode data (frequency, magnitude dB, phase deg, "
                        "coherence, model) for the dashboard")
    common(i)
    i.set_defaults(func=run_impedance)

    gr = _common.add_parser(kinds, "gravity", "gravity of foot + foot-plate from "
                            "anthropometrics (eq. 3.15-3.16, Table 1)",
                            "talus identify gravity --body-mass-kg 68 --foot-length-m 0.253 "
                            "--profile subject.json -o subject.json")
    gr.add_argument("--body-mass-kg", type=float)
    gr.add_argument("--foot-length-m", type=float)
    gr.add_argument("--mockup", action="store_true",
                    help="the mock-up: only the foot-plate counts (sec. 3.4.2)")
    gr.add_argument("--plate-mass-kg", type=float, default=0.272)
    gr.add_argument("--plate-com-m", type=float, default=0.047)
    gr.add_argument("--profile", metavar="P.json",
                    help="base profile (its inertia, damping, friction are kept); without "
                         "it, --inertia is needed to make a complete profile")
    gr.add_argument("--inertia", type=float, metavar="KG_M2",
                    help="inertia for a profile made from gravity alone")
    common(gr, plot=False)
    gr.set_defaults(func=run_gravity)

    c = _common.add_parser(kinds, "combine", "the estimator profile: the subject's model "
                           "with the robot's friction",
                           "talus identify combine --robot robot.json --subject subject.json "
                           "-o profile.json")
    c.add_argument("--robot", required=True, metavar="R.json")
    c.add_argument("--subject", required=True, metavar="S.json")
    common(c, plot=False)
    c.set_defaults(func=run_combine)

    b = _common.add_parser(kinds, "bench", "time the identifications on a simulated 60-s "
                           "2 kHz run (prints figures)", "talus identify bench")
    b.add_argument("--repeat", type=int, default=5)
    b.set_defaults(func=run_bench)


def _no_kind(args) -> int:
    args._parser.print_help()
    return 2


def _progress(args, message: str) -> None:
    if not getattr(args, "quiet", False):
        print(f"talus identify: {message}", file=sys.stderr, flush=True)


def _source(path: str, rec) -> dict[str, Any]:
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return {"path": os.path.abspath(path), "sha256": digest, "samples": len(rec),
            "duration_s": float(rec.t_s[-1] - rec.t_s[0]), "sample_rate_hz": rec.sample_rate_hz}


def _read(args):
    from sessions.recording_csv import read_recording
    _progress(args, f"reading {args.recording}")
    rec = read_recording(args.recording, sample_rate_hz=None)
    return rec, _source(args.recording, rec)


def _nest(flat: dict[str, float]) -> dict[str, Any]:
    """``{"friction.coulomb_nm": x}`` -> ``{"friction": {"coulomb_nm": x}}``."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _write_json(path: str, obj: Any) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(json.dumps(_json_safe(obj), indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, p)


def _emit(args, profile, values: dict[str, Any], uncertainties: dict[str, Any],
          details: dict[str, Any], outputs: dict[str, str]) -> int:
    if args.output:
        _write_json(args.output, profile.to_dict())
        outputs["profile"] = os.path.abspath(args.output)
        _progress(args, f"wrote {args.output}")
    report = {"values": values, "uncertainties": uncertainties, **details,
              "outputs": outputs}
    if args.json:
        print(json.dumps(_json_safe(report), indent=1))
    else:
        for line in _lines(values, uncertainties):
            print(line)
    return 0


def _lines(values: dict[str, Any], unc: dict[str, Any], prefix: str = ""):
    for key, value in values.items():
        if isinstance(value, dict):
            yield from _lines(value, unc.get(key, {}) if isinstance(unc, dict) else {},
                              prefix + key + ".")
        else:
            se = unc.get(key) if isinstance(unc, dict) else None
            tail = f" +/- {se:.3g}" if isinstance(se, float) and math.isfinite(se) else ""
            yield f"{prefix}{key} = {value:.6g}{tail}"


def run_friction(args) -> int:
    from estimation.errors import IdentificationError
    from estimation.identify import identify_friction, robot_profile, thesis_arithmetic
    from estimation.model import gravity_torque_nm

    rec, source = _read(args)
    base = _common.read_profile(args.profile) if args.profile else None
    inertia, inertia_source, other = args.inertia, "--inertia", None
    if base is not None:
        inertia, inertia_source = base.inertia_kg_m2, f"profile {args.profile}"
        if args.gravity:
            other = gravity_torque_nm(rec.theta_rad, base.gravity)
    elif args.gravity:
        raise IdentificationError("--gravity needs --profile (the gravity to subtract)")
    _progress(args, f"fitting the ramp ({len(rec)} samples)")
    fit = identify_friction(rec.t_s, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm,
                            inertia_kg_m2=inertia, inertia_source=inertia_source,
                            tau_other_nm=other, method=args.method,
                            stick_velocity_rad_s=args.stick_velocity)
    profile = robot_profile(fit, base=base, source=source)
    outputs: dict[str, str] = {}
    if args.plot:
        from server.cli.identify_plots import friction_figure
        friction_figure(rec.t_s, rec.theta_dot_rad_s, rec.tau_robot_nm, fit, args.plot)
        outputs["plot"] = os.path.abspath(args.plot)
    values = {"friction": fit.friction_dict()}
    unc = _nest(fit.uncertainties())
    details = {
        "method": fit.method,
        "inertia_kg_m2": fit.inertia_kg_m2, "inertia_source": fit.inertia_source,
        "thesis_eq_3_10_as_printed": {"coulomb_nm": fit.coulomb_naive_nm,
                                      "viscous_nm_s_per_rad":
                                          abs(fit.ramp_slope_nm_per_s)
                                          / fit.line_slope_rad_per_s2},
        "thesis_arithmetic": thesis_arithmetic(inertia_kg_m2=fit.inertia_kg_m2),
        "fit": fit.summary(), "source": source,
    }
    return _emit(args, profile, values, unc, details, outputs)


def run_impedance(args) -> int:
    from estimation.errors import IdentificationError
    from estimation.identify import identify_impedance, subject_profile

    rec, source = _read(args)
    base = _common.read_profile(args.profile) if args.profile else None
    pert = rec.extra.get("tau_perturbation_nm")
    fr = base.friction if base is not None else None
    has_friction = fr is not None and (fr.static_nm > 0 or fr.coulomb_nm > 0
                                       or fr.viscous_nm_s_per_rad > 0)
    method = args.method
    if method == "auto" and not has_friction:
        method = "plain"
    if method != "plain":
        if not has_friction:
            raise IdentificationError(f"--method {method} needs --profile with the robot's "
                                      f"friction (a robot profile from `talus identify "
                                      f"friction`); use --method plain without one")
        return _run_friction_aware(args, rec, source, base, pert, method)
    _progress(args, f"frequency response and fit ({len(rec)} samples, "
                    f"segments {args.segment_s or 'auto'}, band to {args.max_frequency_hz:g} Hz)")
    fit = identify_impedance(rec.t_s, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm,
                             kv_nm_per_rad=args.kv, bv_nm_s_per_rad=args.bv,
                             theta_ref_rad=rec.theta_ref_rad, tau_perturbation_nm=pert,
                             max_frequency_hz=args.max_frequency_hz, segment_s=args.segment_s,
                             min_coherence=args.min_coherence,
                             gravity=base.gravity if base is not None else None)
    profile = subject_profile(fit, base=base, source=source)
    outputs: dict[str, str] = {}
    if args.plot:
        from server.cli.identify_plots import bode_figure
        bode_figure(fit, args.plot)
        outputs["plot"] = os.path.abspath(args.plot)
    if args.bode_json:
        _write_json(args.bode_json, fit.bode_data())
        outputs["bode_json"] = os.path.abspath(args.bode_json)
    details = {"method": "plain", "fit": fit.summary(), "source": source}
    return _emit(args, profile, fit.values(), fit.uncertainties(), details, outputs)


def _run_friction_aware(args, rec, source, base, pert, method: str) -> int:
    """``talus identify impedance`` with the profile's friction taken out."""
    from estimation.identify import identify_impedance_friction_aware, subject_profile

    grav = base.gravity if base.gravity.mass_kg > 0 else None
    _progress(args, f"friction-aware fit ({method}, {len(rec)} samples, friction "
                    f"{base.friction.to_dict()})")
    fit = identify_impedance_friction_aware(
        rec.t_s, rec.theta_rad, rec.tau_robot_nm, friction=base.friction,
        kv_nm_per_rad=args.kv, bv_nm_s_per_rad=args.bv, gravity=grav, method=method,
        theta_dot_rad_s=rec.theta_dot_rad_s, theta_ref_rad=rec.theta_ref_rad,
        tau_perturbation_nm=pert)
    profile = subject_profile(fit, base=base, source=source)
    outputs: dict[str, str] = {}
    if args.plot and fit.plain_fit is not None:
        from server.cli.identify_plots import bode_figure
        bode_figure(fit.plain_fit, args.plot, aware=fit)
        outputs["plot"] = os.path.abspath(args.plot)
    elif args.plot:
        _progress(args, f"no Bode plot: the plain fit failed ({fit.plain_error})")
    bode = fit.bode_data()
    if args.bode_json and bode is not None:
        _write_json(args.bode_json, bode)
        outputs["bode_json"] = os.path.abspath(args.bode_json)
    details = {"method": f"friction-aware ({method})", "fit": fit.summary(),
               "friction_bias": fit.friction_bias(), "plain": fit.plain,
               "plain_error": fit.plain_error, "source": source}
    return _emit(args, profile, fit.values(), fit.uncertainties(), details, outputs)


def run_gravity(args) -> int:
    from estimation.errors import IdentificationError
    from estimation.identify import identify_gravity, subject_profile

    fit = identify_gravity(args.body_mass_kg, args.foot_length_m, mockup=args.mockup,
                           plate_mass_kg=args.plate_mass_kg, plate_com_m=args.plate_com_m)
    base = _common.read_profile(args.profile) if args.profile else None
    if base is None and args.inertia is not None:
        from estimation.profile import NO_FRICTION, Profile
        base = Profile.from_dict({"inertia_kg_m2": args.inertia, "damping_nm_s_per_rad": 0.0,
                                  "gravity": fit.gravity_dict(),
                                  "friction": NO_FRICTION.to_dict()})
    if base is None and args.output:
        raise IdentificationError("a profile needs an inertia: give --profile (e.g. the "
                                  "impedance profile) or --inertia to write -o")
    profile = subject_profile(gravity=fit, base=base) if base is not None else None
    values = {"gravity": fit.gravity_dict()}
    details = {"fit": fit.summary(),
               "parts": {"m_foot_kg": fit.m_foot_kg, "x_foot_m": fit.x_foot_m}}
    if profile is None:
        report = {"values": values, "uncertainties": {}, **details, "outputs": {}}
        if args.json:
            print(json.dumps(_json_safe(report), indent=1))
        else:
            for line in _lines({**values, **details["parts"]}, {}):
                print(line)
        return 0
    return _emit(args, profile, values, {}, details, {})


def run_combine(args) -> int:
    from estimation.identify import combine_profiles

    robot = _common.read_profile(args.robot)
    subject = _common.read_profile(args.subject)
    profile = combine_profiles(robot, subject)
    body = profile.to_dict()
    values = {k: v for k, v in body.items() if k != "provenance"}
    unc = _nest(dict((profile.provenance or {}).get("uncertainties", {})))
    return _emit(args, profile, values, unc, {}, {})


def run_bench(args) -> int:
    from estimation.identify.bench import main as bench_main
    from estimation.identify.bench_friction import main as friction_bench_main
    rc = bench_main(["--repeat", str(args.repeat)])
    return rc or friction_bench_main(["--repeat", str(args.repeat)])
