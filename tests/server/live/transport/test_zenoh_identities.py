"""A real Zenoh router with Talus's CA and generated rules, and clients with three identities.

robot-1 and robot-2 (each its own certificate), a worker and the API, all in client mode
over mutual TLS to one router on loopback: robot-2's certificate cannot publish robot-1's
samples, serve or send robot-1's commands, or read its estimates; a client without a
certificate cannot connect (neither over tls nor plain tcp on the same port); the API's
commands and the robots' controller states flow.
"""

from __future__ import annotations

import json
import threading
import time

import pytest

from server.live.robot import controller as wc
from server.live.robot.command_client import ControllerClient
from server.live.robot.robot_control import ControllerEndpoint, SimController
from server.live.robot.robot_sim import SimSource
from server.live.transport import pki, zenoh_tls
from server.live.transport.zenoh_config import build_config
from tests.server.live.conftest import free_port

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

STOP = b'{"v":1,"stop":true}'


class Inbox:
    def __init__(self):
        self.keys: list[str] = []
        self.cond = threading.Condition()

    def __call__(self, sample) -> None:
        with self.cond:
            self.keys.append(str(sample.key_expr))
            self.cond.notify_all()

    def wait(self, pred, timeout: float = 5.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: pred(self.keys), timeout=timeout)


@pytest.fixture(scope="module")
def plane(tmp_path_factory):
    import zenoh
    d = pki.init(tmp_path_factory.mktemp("pki"))
    ids = {n: pki.issue(d, k, n if k in ("robot", "bridge") else None)
           for k, n in (("robot", "robot-1"), ("robot", "robot-2"), ("worker", "worker"),
                        ("api", "api"), ("router", "router"))}
    port = free_port()
    router_file = zenoh_tls.write(d / "router.json5",
                                  zenoh_tls.router_config(d, [f"tls/127.0.0.1:{port}"]))
    router = zenoh.open(build_config("router", config_file=str(router_file)))
    sessions = {}
    for name in ("robot-1", "robot-2", "worker", "api"):
        path = zenoh_tls.write(d / f"{name}.json5", zenoh_tls.client_config(
            d, ids[name], [f"tls/localhost:{port}"]))
        sessions[name] = zenoh.open(build_config("client", config_file=str(path)))
    yield {"dir": d, "port": port, "router": router, **sessions}
    for s in sessions.values():
        s.close()
    router.close()


def test_the_keys_are_mode_0600_and_the_cns_name_the_identities(plane):
    d = plane["dir"]
    for ident in pki.identities(d):
        assert (d / ident.key).stat().st_mode & 0o777 == 0o600
    assert (d / "ca.key").stat().st_mode & 0o777 == 0o600
    assert {i.cn for i in pki.identities(d)} == {"robot:robot-1", "robot:robot-2",
                                                 "worker:worker", "api:api", "router:router"}


def test_each_certificate_is_the_cas_own_for_client_and_server_alike(plane):
    """Made with the cryptography package: every identity's certificate is signed by the
    CA, names its CN, localhost and 127.0.0.1, and serves a TLS client and server alike."""
    import ipaddress

    from cryptography import x509
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    d = plane["dir"]
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for ident in pki.identities(d):
        cert = x509.load_pem_x509_certificate((d / ident.cert).read_bytes())
        cert.verify_directly_issued_by(ca)          # raises if not the CA's
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn == ident.cn
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in san.get_values_for_type(x509.DNSName)
        assert ipaddress.ip_address("127.0.0.1") in san.get_values_for_type(x509.IPAddress)
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(usage)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca


def test_robot_2_cannot_publish_robot_1s_samples(plane):
    seen = Inbox()
    sub = plane["worker"].declare_subscriber("talus/robots/robot-1/samples", seen)
    try:
        for _ in range(100):     # until the subscription has reached the router
            plane["robot-1"].put("talus/robots/robot-1/samples", b"real")
            if seen.wait(lambda k: k, 0.05):
                break
        n0 = len(seen.keys)
        for _ in range(50):
            plane["robot-2"].put("talus/robots/robot-1/samples", b"forged")
        plane["robot-1"].put("talus/robots/robot-1/samples", b"real")
        assert seen.wait(lambda k: len(k) >= n0 + 1)
        time.sleep(0.3)
        assert len(seen.keys) == n0 + 1     # the real one only: no forged sample
    finally:
        sub.undeclare()


def test_robot_2_cannot_command_or_serve_robot_1_and_the_api_can(plane):
    ctl = SimController(SimSource("mockup-test2"))
    ctl.prime()
    endpoint = ControllerEndpoint(plane["robot-1"], "robot-1", ctl)
    client = ControllerClient(plane["api"])
    impostor = None
    try:
        deadline = time.monotonic() + 10       # the robot's controller states reach the API
        while client.latest("robot-1") is None and time.monotonic() < deadline:
            endpoint.flush(force=True)
            time.sleep(0.05)
        assert client.latest("robot-1")["accepts_commands"] is True
        ctl.apply(wc.Command("set", mode="active-1"))
        for who in ("robot-2", "worker"):
            replies = list(plane[who].get("talus/robots/robot-1/command", payload=STOP,
                                          timeout=1.0))
            assert [r for r in replies if r.ok is not None] == [], who
        assert endpoint.commands == 0 and ctl.current().mode == "active-1"
        # robot-2 offers to answer robot-1's commands (its own queries would reach it
        # inside its session, hence asked above, before)
        impostor = plane["robot-2"].declare_queryable(
            "talus/robots/robot-1/command",
            lambda q: q.reply(q.key_expr, b'{"ok":true,"mode":"forged"}'))
        time.sleep(0.3)
        outcome = client.command("robot-1", STOP)
        assert outcome.status == "answered" and outcome.answer["ok"] is True
        assert outcome.answer["mode"] == "idle"     # robot-1's answer, not the impostor's
        assert endpoint.commands == 1 and ctl.current().mode == "idle"
    finally:
        client.close()
        if impostor is not None:
            impostor.undeclare()
        endpoint.close()


def test_robot_2_cannot_read_robot_1s_estimates_and_the_api_does(plane):
    api_in, spy = Inbox(), Inbox()
    subs = [plane["api"].declare_subscriber("talus/robots/robot-1/estimates", api_in),
            plane["robot-2"].declare_subscriber("talus/robots/robot-1/estimates", spy),
            plane["robot-2"].declare_subscriber("talus/robots/robot-1/samples", spy)]
    try:
        for _ in range(100):
            plane["worker"].put("talus/robots/robot-1/estimates", b"est")
            plane["robot-1"].put("talus/robots/robot-1/samples", b"real")
            if api_in.wait(lambda k: len(k) >= 3, 0.05):
                break
        assert len(api_in.keys) >= 3
        # robot-1 may not forge estimates either
        n0 = len(api_in.keys)
        for _ in range(20):
            plane["robot-1"].put("talus/robots/robot-1/estimates", b"forged")
        plane["worker"].put("talus/robots/robot-1/estimates", b"est")
        assert api_in.wait(lambda k: len(k) >= n0 + 1)
        time.sleep(0.3)
        assert len(api_in.keys) == n0 + 1
        assert spy.keys == []
    finally:
        for s in subs:
            s.undeclare()


@pytest.mark.parametrize("how", ["tls-without-certificate", "tcp-same-port"])
def test_a_client_without_a_certificate_cannot_connect(plane, how):
    import zenoh
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if how == "tcp-same-port":
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{plane['port']}"]))
    else:
        conf.insert_json5("connect/endpoints", json.dumps([f"tls/localhost:{plane['port']}"]))
        conf.insert_json5("transport/link/tls/root_ca_certificate",
                          json.dumps(str(plane["dir"] / "ca.pem")))
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf).close()


def test_a_workers_advanced_subscriber_recovers_a_robots_cache_through_the_rules(plane):
    """History (a late subscriber) comes from the robot's own cache: the queries and
    replies of the advanced publisher and subscriber pass the generated rules."""
    from server.live.transport.reliable import advanced_publisher, advanced_subscriber
    pub = advanced_publisher(plane["robot-1"], "talus/robots/robot-1/samples", cache_s=1.0,
                             samples_per_frame=20)
    got: list[bytes] = []
    cond = threading.Condition()

    def on(sample):
        with cond:
            got.append(sample.payload.to_bytes())
            cond.notify_all()
    sub = None
    try:
        for i in range(10):
            pub.put(f"frame-{i}".encode())
        sub = advanced_subscriber(plane["worker"], "talus/robots/*/samples", on)
        with cond:
            assert cond.wait_for(lambda: len(got) >= 10, timeout=10), got
        assert got[:10] == [f"frame-{i}".encode() for i in range(10)]
    finally:
        if sub is not None:
            sub.undeclare()
        pub.undeclare()
