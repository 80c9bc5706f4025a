"""``talus user`` and ``talus serve``'s refusals, and the settings' secret handling."""

from __future__ import annotations

import io
import os
import stat

import pytest

from server.auth import security
from server.cli.main import main
from server.settings import SettingsError, init_secret, load_settings
from sessions.store import open_store

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server


def test_user_add_reads_the_password_from_stdin(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("sys.stdin", io.StringIO("a long password\n"))
    assert main(["user", "add", "--username", "alice", "--role", "therapist",
                 "--data-dir", str(tmp_path)]) == 0
    assert "added therapist alice" in capsys.readouterr().out
    store = open_store(data_dir=tmp_path)
    user, password_hash = store.user_credentials("alice")
    assert user["role"] == "therapist" and password_hash.startswith("$argon2")
    assert security.verify_password(password_hash, "a long password")
    assert not security.verify_password(password_hash, "a long password\n")
    store.close()
    monkeypatch.setattr("sys.stdin", io.StringIO("short\n"))
    assert main(["user", "add", "--username", "bob", "--role", "admin",
                 "--data-dir", str(tmp_path)]) == 2
    monkeypatch.setattr("sys.stdin", io.StringIO("another password\n"))
    assert main(["user", "add", "--username", "alice", "--role", "admin",
                 "--data-dir", str(tmp_path)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_serve_refuses_to_start_without_a_secret(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("TALUS_SECRET_KEY", raising=False)
    assert main(["serve", "--data-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "TALUS_SECRET_KEY" in err and "--init-secret" in err
    assert not (tmp_path / "secret.key").exists()   # nothing invented silently


def test_settings_secret_rules(tmp_path, monkeypatch):
    monkeypatch.delenv("TALUS_SECRET_KEY", raising=False)
    with pytest.raises(SettingsError, match="TALUS_SECRET_KEY"):
        load_settings(data_dir=tmp_path)
    with pytest.raises(SettingsError, match="too short"):
        load_settings(secret_key="short")
    path = init_secret(tmp_path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert len(load_settings(data_dir=tmp_path).secret_key.get_secret_value()) >= 32
    assert init_secret(tmp_path) == path and path.read_text() == path.read_text()
    os.chmod(path, 0o644)
    with pytest.raises(SettingsError, match="chmod 600"):
        load_settings(data_dir=tmp_path)
    monkeypatch.setenv("TALUS_SECRET_KEY", "e" * 40)
    assert load_settings().secret_key.get_secret_value() == "e" * 40
    monkeypatch.setenv("TALUS_TOKEN_EXPIRE_MINUTES", "-5")
    with pytest.raises(SettingsError, match="TOKEN_EXPIRE_MINUTES"):
        load_settings()


def test_serve_binds_loopback_by_default():
    from server.cli.main import build_parser
    args = build_parser().parse_args(["serve", "--data-dir", "x"])
    assert args.host == "127.0.0.1" and args.simulate is False
    args = build_parser().parse_args(["serve", "--simulate", "--simulate-protocol", "p"])
    assert args.simulate and args.simulate_protocol == "p"


def test_simulated_demo_profile_matches_the_simulated_plant(tmp_path):
    from estimation.sim import Simulation
    from server.cli import stack
    from server.cli.main import build_parser
    args = build_parser().parse_args(["serve", "--simulate"])
    assert args.simulate_friction_scale == pytest.approx(0.1)
    args = build_parser().parse_args(["robot-sim", "--robot-id", "r", "--friction-scale", "0.1"])
    assert args.friction_scale == pytest.approx(0.1)
    assert stack.ESTIMATOR == "kalman"
    # the profile handed to the worker has the friction of the plant robot-sim runs
    plant = Simulation(protocol=stack.SIM_PROTOCOL, friction_scale=0.1).plant.friction
    prof = stack.sim_profile(stack.SIM_PROTOCOL, 0.1).friction
    assert prof.static_nm == pytest.approx(plant.static_nm) == pytest.approx(0.388)
    assert prof.coulomb_nm == pytest.approx(plant.coulomb_nm)
