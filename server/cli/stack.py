"""``talus serve --simulate``: the whole stack on one machine.

One process holds the store (SQLite in the data folder), the API and the dashboard
(FastAPI + uvicorn), the live hub and the 3D view, and a Zenoh router on a private
loopback port; the simulated robot (``talus robot-sim``, a protocol in a loop; with
``--robots N`` N of them, ``sim-1`` .. ``sim-N``, each with its own subject) and the
estimation worker (``talus worker``, which also records live sessions to the store) run
as child processes that connect to that router. The children are supervised
(:mod:`server.cli.supervisor`): one that exits is restarted with backoff, and the live
page of the simulated robot says so; an :class:`~server.live.failover.watch.EstimationWatch` marks
a live session ``interrupted`` when no worker estimates its robot for 2 s. Everything
listens on 127.0.0.1 unless ``--host`` says otherwise; the viser servers always stay on
127.0.0.1 behind the login.

The Zenoh plane has identities on its own: the first start makes a private CA and the
router's, the worker's and each simulated robot's certificate in ``DATA/pki``
(:mod:`server.live.transport.pki`); the router listens on ``tls/127.0.0.1:PORT`` with mutual TLS and
the access control generated from them (:mod:`server.live.transport.acl`), and the children join
it as clients with their own certificates. The API's session is the router itself.
``--zenoh-insecure-lab-bench`` runs plain tcp on loopback instead (a lab bench).

First start: the admin password comes from ``TALUS_ADMIN_PASSWORD`` or is asked for
(getpass, twice); the user is ``admin``, who has every permission (users, audit, patient
data, sessions). With ``--simulate`` a demo subject and its profile on the simulated
robot are made too, so the admin can record from the live monitor at once.
Secrets follow :mod:`server.settings`: without ``TALUS_SECRET_KEY``, ``--simulate``
writes a random ``secret.key`` (mode 0600) into the data folder and says so.
"""

from __future__ import annotations

import getpass
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

SIM_ROBOT = "sim-1"
SIM_SUBJECT = "SIM-01"
#: ``--robots N``: robot i (1-based) is ``sim-i`` with subject ``SIM-0i``, simulated from
#: the subject presets in turn (estimation.sim.subject), seed i - 1.
SIM_PRESETS = ("healthy-adult", "stroke-weak-plantarflexors", "elderly")
#: passive then active-2 (Table 4, K_v 30, B_v 5): shows both parts of the ankle torque
SIM_PROTOCOL = "ankle-test3"
#: the thesis's choice (and the registry's best on its protocols)
ESTIMATOR = "kalman"
#: the simulated robot's friction, as a fraction of the thesis's (static 3.88 N m): a
#: tenth, like the independent reference simulator's mock-up recordings. With the full
#: friction the joint sticks in the active phases and the ankle torque inside +/-3.88 N m
#: is unobservable from the robot's own sensors.
FRICTION_SCALE = 0.1


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _say(msg: str) -> None:
    print(f"talus serve: {msg}", flush=True)


def _admin_password() -> str:
    """The first admin's password, held to the policy of :mod:`server.auth.passwords` like any
    other account's (a weak demo password is refused, not kept)."""
    from server.auth.passwords import PasswordPolicyError, check_password
    pw = os.environ.get("TALUS_ADMIN_PASSWORD")
    if pw:
        try:
            return check_password(pw, "admin")
        except PasswordPolicyError as exc:
            raise SystemExit(f"talus serve: TALUS_ADMIN_PASSWORD: {exc}") from None
    if not sys.stdin.isatty():
        raise SystemExit("talus serve: first start: set TALUS_ADMIN_PASSWORD (no terminal to "
                         "ask for the admin password)")
    while True:
        pw = getpass.getpass("New password for user 'admin' (a long phrase of unrelated "
                             "words): ")
        try:
            check_password(pw, "admin")
        except PasswordPolicyError as exc:
            print(exc)
            continue
        if getpass.getpass("Again: ") == pw:
            return pw
        print("the two passwords differ")


def _friction_scale(args) -> float:
    scale = getattr(args, "simulate_friction_scale", None)
    scale = FRICTION_SCALE if scale is None else float(scale)
    if not scale >= 0.0:
        raise SystemExit(f"talus serve: --simulate-friction-scale must be >= 0, got {scale}")
    return scale


def sim_profile(protocol: str = SIM_PROTOCOL, friction_scale: float = FRICTION_SCALE,
                subject: str | None = None):
    """The nominal profile of the plant the simulated robot runs (same friction)."""
    from estimation.sim import Simulation
    return Simulation(protocol=protocol, subject=subject, friction_scale=friction_scale).profile


def sim_robots(n: int) -> list[tuple[str, str, str]]:
    """``(robot_id, subject_code, subject_preset)`` of ``--robots n``."""
    return [(SIM_ROBOT if i == 0 else f"sim-{i + 1}", SIM_SUBJECT if i == 0 else
             f"SIM-{i + 1:02d}", SIM_PRESETS[i % len(SIM_PRESETS)]) for i in range(n)]


def _robot_count(args) -> int:
    n = int(getattr(args, "robots", None) or 1)
    if not 1 <= n <= 64:
        raise SystemExit(f"talus serve: --robots must be in 1..64, got {n}")
    return n


def ensure_accounts(store, simulate: bool, protocol: str = SIM_PROTOCOL,
                    friction_scale: float = FRICTION_SCALE, robots: int = 1) -> None:
    """The first start's admin (and, simulating, a demo subject and its profiles)."""
    from server.auth.security import hash_password
    if store.user_count() == 0:
        pw = _admin_password()
        store.create_user("admin", hash_password(pw), "admin")
        _say("created user 'admin'")
    if simulate:
        store.ensure_robot(SIM_ROBOT, "simulated Anklebot")
        if not any(s["code"] == SIM_SUBJECT for s in store.list_subjects()):
            subj = store.create_subject({"code": SIM_SUBJECT, "body_mass_kg": 72.0,
                                         "foot_length_m": 0.26, "affected_side": "left",
                                         "notes": "simulated subject"})
            nominal = sim_profile(protocol, friction_scale)
            store.add_profile(subj["id"], SIM_ROBOT, nominal.to_dict(), source="simulator",
                              recording={"name": f"simulator protocol {protocol}, friction "
                                                 f"x{friction_scale:g}"})
            _say(f"created subject {SIM_SUBJECT} with its nominal profile on {SIM_ROBOT}")
            _identify_demo(store, subj["id"], nominal)
        for robot_id, code, preset in sim_robots(robots)[1:]:
            _more_robot(store, robot_id, code, preset, protocol, friction_scale)


def _more_robot(store, robot_id: str, code: str, preset: str, protocol: str,
                friction_scale: float) -> None:
    """Another simulated robot of ``--robots N`` and its subject (a preset's anthropometrics)
    with the nominal profile of the plant it runs."""
    from estimation.sim import load_subject
    store.ensure_robot(robot_id, f"simulated Anklebot ({preset})")
    if any(s["code"] == code for s in store.list_subjects()):
        return
    sj = load_subject(preset)
    subj = store.create_subject({"code": code, "body_mass_kg": sj.body_mass_kg,
                                 "foot_length_m": sj.foot_length_m, "affected_side": "left",
                                 "notes": f"simulated subject ({preset})"})
    nominal = sim_profile(protocol, friction_scale, preset)
    store.add_profile(subj["id"], robot_id, nominal.to_dict(), source="simulator",
                      recording={"name": f"simulator protocol {protocol}, subject {preset}, "
                                         f"friction x{friction_scale:g}"})
    _say(f"created subject {code} ({preset}) with its nominal profile on {robot_id}")


def _identify_demo(store, subject_id: int, nominal) -> None:
    """Version 2 of the demo subject's profile: its impedance identified (eq. 3.12-3.14)
    from a simulated perturbation run, with the Bode data kept in ``fit_quality``."""
    from estimation.errors import TalusInputError
    from estimation.identify import identify_impedance, subject_profile
    from estimation.sim import Simulation

    sim = Simulation(protocol="identification", friction=False, seed=4)
    b = sim.step(int(round(sim.protocol.duration_s / sim.dt_s)))
    try:
        fit = identify_impedance(b["t_s"], b["theta_rad"], b["theta_dot_rad_s"],
                                 b["tau_robot_nm"], kv_nm_per_rad=float(b["kv_nm_per_rad"][0]),
                                 bv_nm_s_per_rad=float(b["bv_nm_s_per_rad"][0]),
                                 theta_ref_rad=b["theta_ref_rad"],
                                 tau_perturbation_nm=b["tau_perturbation_nm"])
    except TalusInputError as exc:
        _say(f"demo identification failed ({exc}); keeping the nominal profile")
        return
    source = {"recording": "simulator protocol identification (60 s, seed 4)"}
    profile = subject_profile(fit, base=nominal, source=source)
    store.add_profile(subject_id, SIM_ROBOT, profile.to_dict(), source="identification",
                      recording={"name": source["recording"]},
                      fit_quality={**fit.summary(), "bode": fit.bode_data()})
    _say(f"identified {SIM_SUBJECT}'s impedance from a simulated run (profile version 2)")


def _secret(data_dir: Path, simulate: bool) -> None:
    from server.settings import init_secret, secret_path
    if os.environ.get("TALUS_SECRET_KEY") or secret_path(data_dir).exists():
        return
    if not simulate:
        return  # load_settings explains what to do
    path = init_secret(data_dir)
    _say(f"no TALUS_SECRET_KEY: wrote a random secret to {path} (mode 0600); keep it "
         "private, tokens are signed with it")


def _has_command(name: str) -> bool:
    import importlib.util
    return importlib.util.find_spec(f"server.cli.commands.{name}") is not None


class SimRobot(threading.Thread):
    """In-process simulated robot (used when ``talus robot-sim`` is not installed): the
    protocol in a loop, paced at 2 kHz, 20 samples a frame, with its liveliness token."""

    def __init__(self, session, robot_id: str = SIM_ROBOT, protocol: str = SIM_PROTOCOL,
                 friction_scale: float = FRICTION_SCALE):
        super().__init__(daemon=True, name="talus-sim-robot")
        from estimation.sim import Simulation
        self.session = session
        self.robot_id = robot_id
        self.sim = Simulation(protocol=protocol, loop=True, friction_scale=friction_scale)
        self.stop_event = threading.Event()

    def run(self) -> None:
        from server.live import wire
        pub = self.session.declare_publisher(wire.key(wire.SAMPLES_KEY, self.robot_id))
        token = self.session.liveliness().declare_token(wire.key(wire.ALIVE_KEY, self.robot_id))
        n, seq = 20, 0
        t0 = time.monotonic()
        try:
            while not self.stop_event.is_set():
                b = self.sim.step(n)
                pub.put(wire.encode_samples(seq, b["t_s"], b["theta_rad"], b["theta_dot_rad_s"],
                                            b["tau_robot_nm"], b["theta_ref_rad"],
                                            b["tau_ext_nm"]))
                seq += n
                delay = t0 + seq * self.sim.dt_s - time.monotonic()
                if delay > 0:
                    self.stop_event.wait(delay)
        finally:
            token.undeclare()
            pub.undeclare()


def _children(args, zenoh_endpoint: str, data_dir: Path, protocol: str,
              friction_scale: float = FRICTION_SCALE, plane: dict | None = None) -> list:
    """``talus worker`` and ``talus robot-sim`` connected to our router (to supervise),
    each with its own identity's config (``plane``: :func:`_plane`), or plain on a lab
    bench."""
    import json

    from server.cli.supervisor import Child

    def zen(config=None) -> list[str]:
        if plane is None:
            return ["--zenoh-mode", "client", "--zenoh-connect", zenoh_endpoint,
                    "--zenoh-insecure-lab-bench"]
        return ["--zenoh-mode", "client", "--zenoh-config", str(config)]
    exe = [sys.executable, "-m", "server.cli"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("TALUS_ZENOH_")}
    store_opts = (["--database-url", args.database_url] if getattr(args, "database_url", None)
                  else ["--data-dir", str(data_dir)])
    procs = []
    if _has_command("worker"):
        extra = []
        if getattr(args, "simulate", False):
            # robots without a live session are estimated with the simulated plant's profile
            path = data_dir / "sim-profile.json"
            path.write_text(json.dumps(sim_profile(protocol, friction_scale).to_dict()))
            extra = ["--profile", str(path), "--estimator", ESTIMATOR]
        # state only for the robots the store knows or an identity vouches for
        extra += ["--known-robots-only"] + (["--identities", str(data_dir / "pki")]
                                            if plane is not None else [])
        procs.append(Child("worker", [*exe, "worker", *store_opts, *extra,
                                      *zen(plane and plane["worker"])], env))
    else:
        _say("talus worker is not installed: no live estimates")
    if getattr(args, "simulate", False) and _has_command("robot_sim"):
        for i, (robot_id, _, preset) in enumerate(sim_robots(_robot_count(args))):
            subject = [] if i == 0 else ["--subject", preset, "--seed", str(i)]
            procs.append(Child("robot-sim" if i == 0 else f"robot-sim {robot_id}",
                               [*exe, "robot-sim", "--robot-id", robot_id, "--protocol",
                                protocol, "--loop", "--friction-scale", repr(friction_scale),
                                *subject, *zen(plane and plane["robots"][robot_id])],
                               env))
    return procs


def _plane(data_dir: Path, robots: list, port: int) -> dict:
    """The stack's Zenoh plane with identities (server.live.transport.zenoh_tls.local_plane): the
    CA in DATA/pki, the configs in DATA/zenoh."""
    from server.live.transport import zenoh_tls
    first = not (data_dir / "pki" / "ca.pem").exists()
    plane = zenoh_tls.local_plane(data_dir / "pki", [r[0] for r in robots], port,
                                  data_dir / "zenoh")
    if first:
        _say(f"made a private CA and the identities of the router, the worker and "
             f"{', '.join(r[0] for r in robots) or 'no robot'} in {data_dir / 'pki'}")
    return plane


def run(args) -> int:
    """Start the stack; block until Ctrl-C or SIGTERM."""
    import uvicorn

    from server.app import create_app
    from server.dashboard import include_web
    from server.dashboard.live_feed import LiveHub
    from server.live.transport import zenoh_config
    from server.settings import SettingsError, load_settings
    from sessions.store import open_store

    simulate = bool(getattr(args, "simulate", False))
    host = getattr(args, "host", None) or "127.0.0.1"
    port = int(getattr(args, "port", None) or 8000)
    data_dir = Path(getattr(args, "data_dir", None) or os.environ.get("TALUS_DATA_DIR")
                    or "data").expanduser().resolve()
    from sessions.db import private_dir
    private_dir(data_dir)               # mode 0700: it holds the store and the secret
    _secret(data_dir, simulate)
    try:
        settings = load_settings(data_dir=data_dir,
                                 database_url=getattr(args, "database_url", None),
                                 forwarded_allow_ips=getattr(args, "forwarded_allow_ips", None))
    except SettingsError as exc:
        print(f"talus serve: error: {exc}", file=sys.stderr)
        return 2
    import logging
    logging.getLogger("alembic").setLevel(logging.WARNING)   # no migration chatter on start
    store = open_store(data_dir=settings.data_dir, database_url=settings.database_url)
    protocol = getattr(args, "simulate_protocol", None) or SIM_PROTOCOL
    friction_scale = _friction_scale(args)
    ensure_accounts(store, simulate, protocol, friction_scale,
                    _robot_count(args) if simulate else 1)

    zport = free_port()
    plane = None
    if getattr(args, "zenoh_insecure_lab_bench", None):
        endpoint = f"tcp/127.0.0.1:{zport}"
        session = zenoh_config.open_session("router", listen=[endpoint], lab_bench=True)
        _say("plain Zenoh (--zenoh-insecure-lab-bench): any local process can command the "
             "robots; a lab bench only, never with a patient")
    else:
        plane = _plane(data_dir, sim_robots(_robot_count(args)) if simulate else [], zport)
        endpoint = plane["endpoint"]
        session = zenoh_config.open_session("router", config_file=str(plane["router"]))
    from server.live.roster import Roster
    roster = Roster(store, data_dir / "pki" if plane else None)
    hub = LiveHub(session, admit=roster).start()
    from server.dashboard.estimation_alarm import session_recorder
    hub.on_estimation.append(session_recorder(store))
    app = create_app(settings, store=store)
    app.state.talus_robot_roster = roster
    if not hasattr(app.state, "talus_web_settings"):
        include_web(app, settings)
    app.state.talus_live_hub = hub

    from server.cli.supervisor import Supervisor
    from server.live.failover.membership import Membership
    from server.live.failover.watch import EstimationWatch

    def notice(robot_id: str, text: str) -> None:
        hub.notify(robot_id, text)

    def child_event(name: str, text: str) -> None:
        if simulate:
            hub.notify(SIM_ROBOT, f"{name} {text}")
    supervisor = Supervisor(_children(args, endpoint, data_dir, protocol, friction_scale,
                                      plane),
                            on_event=child_event, say=_say).start()
    membership = Membership().attach(session)
    watch = EstimationWatch(store, membership, on_notice=notice).attach(session).start()
    sim = None
    if simulate and not _has_command("robot_sim"):
        sim = SimRobot(session, protocol=protocol, friction_scale=friction_scale)
        sim.start()

    from uvicorn.config import WS_PROTOCOLS
    ws = "websockets-sansio" if "websockets-sansio" in WS_PROTOCOLS else "websockets"
    # proxy headers only from --forwarded-allow-ips, in the app (server/app.py)
    # slow clients: header and body deadlines, a connection cap (server.http.timeouts)
    from server.cli import listening  # where it listens, for talus health
    from server.http.timeouts import uvicorn_options
    server = listening.make_server(uvicorn.Config(app, host=host, port=port,
                                                  log_level="warning", ws=ws, lifespan="on",
                                                  proxy_headers=False,
                                                  **uvicorn_options(settings)), data_dir)
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    robot = ("robots" if _robot_count(args) > 1 else f"live/{SIM_ROBOT}") if simulate \
        else "robots"
    _say(f"data in {data_dir}; Zenoh router on {endpoint}" + (
        f" (mutual TLS, CA and identities in {data_dir / 'pki'})" if plane else ""))
    _say(f"open http://{shown}:{port}/{robot}  (Ctrl-C stops)")

    def _term(*_):
        server.should_exit = True
    signal.signal(signal.SIGTERM, _term)
    try:
        server.run()
    finally:
        server.forget()
        if sim is not None:
            sim.stop_event.set()
            sim.join(timeout=2)
        watch.stop()
        supervisor.stop()
        membership.close()
        viewers = getattr(app.state, "talus_viewer_hub", None)
        if viewers is not None:
            viewers.stop()
        hub.stop()
        session.close()
        store.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m server.cli.stack [--simulate] [--host H] [--port P] [--data-dir D]``."""
    import argparse
    p = argparse.ArgumentParser(prog="python -m server.cli.stack",
                                description=__doc__.split("\n")[0])
    p.add_argument("--simulate", action="store_true")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--data-dir", default=os.environ.get("TALUS_DATA_DIR"))
    p.add_argument("--simulate-protocol", default=None)
    p.add_argument("--simulate-friction-scale", type=float, default=FRICTION_SCALE)
    p.add_argument("--robots", type=int, default=1)
    p.add_argument("--database-url", default=os.environ.get("TALUS_DATABASE_URL"))
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
