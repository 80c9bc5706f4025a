"""server.live.transport.zenoh_config: what every component's Zenoh session is built with."""

from __future__ import annotations

import argparse
import json

import pytest

from server.cli.commands import _common
from server.live.transport import zenoh_config


def _get(config, key):
    return json.loads(config.get_json(key))


def test_defaults_scouting_off_fast_retry_loopback_listener():
    c = zenoh_config.build_config("peer")
    assert _get(c, "mode") == "peer"
    assert _get(c, "scouting/multicast/enabled") is False
    retry = _get(c, "connect/retry")
    assert retry["period_init_ms"] == 100 and retry["period_max_ms"] <= 250
    assert _get(c, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(c, "connect/timeout_ms")["client"] == -1
    c = zenoh_config.build_config("client", ["tcp/127.0.0.1:7447"])
    assert _get(c, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(c, "transport/link/tx/lease") == 10000        # the lease stays Zenoh's


def test_options_and_environment(monkeypatch):
    monkeypatch.setenv("TALUS_ZENOH_MODE", "client")
    monkeypatch.setenv("TALUS_ZENOH_CONNECT", "tcp/10.0.0.5:7447, tcp/10.0.0.6:7447")
    p = argparse.ArgumentParser()
    _common.add_zenoh_options(p)
    zenoh_config.add_config_file_option(p)
    args = p.parse_args([])
    assert zenoh_config.endpoints_from_args(args) == (
        "client", ["tcp/10.0.0.5:7447", "tcp/10.0.0.6:7447"], [])
    args = p.parse_args(["--zenoh-mode", "peer", "--zenoh-connect", "tcp/127.0.0.1:1",
                         "--zenoh-listen", "tcp/127.0.0.1:2"])
    assert zenoh_config.endpoints_from_args(args) == (
        "peer", ["tcp/127.0.0.1:1"], ["tcp/127.0.0.1:2"])


def test_bad_mode_and_endpoint_are_refused():
    with pytest.raises(ValueError, match="mode"):
        zenoh_config.build_config("broker")
    with pytest.raises(ValueError, match="endpoint"):
        zenoh_config.build_config("client", ["127.0.0.1:7447"])
