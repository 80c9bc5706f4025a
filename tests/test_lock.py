"""The locks: what scripts/setup installs is what the suite runs with, and stays so.

requirements/dev.lock pins the whole dependency tree with hashes; scripts/setup installs
it, scripts/check compares the venv with it first (scripts/lockcheck.py), and the
Dockerfile installs requirements/runtime.lock, held to the same versions. These tests
check the venv running them, the check's own verdicts on a doctored lock, and that the
locks agree with pyproject.toml's ranges and with each other.
"""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parent.parent
DEV_LOCK = ROOT / "requirements" / "dev.lock"
RUNTIME_LOCK = ROOT / "requirements" / "runtime.lock"

_spec = importlib.util.spec_from_file_location("lockcheck", ROOT / "scripts" / "lockcheck.py")
lockcheck = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(lockcheck)


def _run_check(*args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "TALUS_LOCK_FILE"}
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "lockcheck.py"), *args],
                          capture_output=True, text=True, env=env, timeout=60)


def test_this_venv_holds_exactly_the_locked_versions():
    # the lock that set up this venv: dev.lock, or the scratch lock of check-newest
    lock = Path(os.environ.get("TALUS_LOCK_FILE") or DEV_LOCK)
    problems, _ = lockcheck.compare(lockcheck.read_lock(lock), lockcheck.installed())
    assert problems == [], f"run scripts/setup: {problems}"


def test_the_check_names_a_package_at_another_version(tmp_path):
    numpy = lockcheck.installed()["numpy"]
    doctored = tmp_path / "dev.lock"
    text = DEV_LOCK.read_text()
    # every numpy pin (one per Python) moved to a version nobody has
    doctored.write_text(re.sub(r"(?m)^numpy==[^\s;]+", "numpy==0.0.1", text))
    done = _run_check("--lock", str(doctored))
    assert done.returncode == 1, done.stdout + done.stderr
    assert f"numpy: locked 0.0.1, installed {numpy}" in done.stderr
    assert "scripts/setup" in done.stderr


def test_the_check_names_a_missing_package_and_refuses_an_unreadable_lock(tmp_path):
    lock = tmp_path / "dev.lock"
    lock.write_text("numpy==" + lockcheck.installed()["numpy"] + " \\\n"
                    "    --hash=sha256:00\n"
                    "no-such-package-talus==1.0 \\\n    --hash=sha256:00\n")
    done = _run_check("--lock", str(lock))
    assert done.returncode == 1
    assert "no-such-package-talus: locked 1.0, not installed" in done.stderr
    assert "1 of 2 locked" in done.stderr

    lock.write_text("numpy>=2\n")
    done = _run_check("--lock", str(lock))
    assert done.returncode == 2
    assert "not a 'name==version' pin" in done.stderr
    done = _run_check("--lock", str(tmp_path / "absent.lock"))
    assert done.returncode == 2 and "cannot read the lock" in done.stderr


def test_a_marker_picks_one_pin_per_python(tmp_path):
    lock = tmp_path / "x.lock"
    lock.write_text("foo==1.0 ; python_full_version < '3.0' \\\n    --hash=sha256:00\n"
                    "foo==2.0 ; python_full_version >= '3.0' \\\n    --hash=sha256:00\n"
                    "bar==1.0 ; sys_platform == 'no-such-platform'\n")
    assert lockcheck.read_lock(lock) == {"foo": "2.0"}
    assert lockcheck.read_lock(lock, this_python_only=False) == {"foo": "1.0", "bar": "1.0"}


def _pins_with_hashes(path: Path) -> dict[str, bool]:
    """{pin line: carries a --hash} for every pin of a lock, whatever its marker."""
    pins: dict[str, bool] = {}
    current = None
    for line in path.read_text().splitlines():
        if line and line[0] not in " #":
            current = line.rstrip(" \\")
            pins[current] = False
        elif current and line.strip().startswith("--hash=sha256:"):
            pins[current] = True
    return pins


@pytest.mark.parametrize("lock", [DEV_LOCK, RUNTIME_LOCK], ids=lambda p: p.name)
def test_every_pin_carries_its_hash(lock):
    pins = _pins_with_hashes(lock)
    assert len(pins) > 50
    assert [pin for pin, hashed in pins.items() if not hashed] == []


def _pyproject_requirements() -> tuple[list[Requirement], list[Requirement]]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    runtime = [Requirement(r) for r in project["dependencies"]]
    dev = [Requirement(r) for r in project["optional-dependencies"]["dev"]]
    return runtime, dev


def test_the_locks_satisfy_pyproject_ranges():
    # a requirement added to or narrowed in pyproject.toml without `scripts/lock` shows here
    runtime, dev = _pyproject_requirements()
    dev_pins = lockcheck.read_lock(DEV_LOCK)
    runtime_pins = lockcheck.read_lock(RUNTIME_LOCK)
    for pins, requirements in ((dev_pins, runtime + dev), (runtime_pins, runtime)):
        for req in requirements:
            name = lockcheck.normalize(req.name)
            assert name in pins, f"{req} is not in the lock: run scripts/lock"
            assert req.specifier.contains(pins[name], prereleases=True), (
                f"{name} {pins[name]} is outside pyproject's {req.specifier}: run scripts/lock")


def test_the_image_runs_the_versions_the_suite_tested():
    dev_pins = lockcheck.read_lock(DEV_LOCK, this_python_only=False)
    runtime_pins = lockcheck.read_lock(RUNTIME_LOCK, this_python_only=False)
    differ = {n: (v, dev_pins.get(n)) for n, v in runtime_pins.items() if dev_pins.get(n) != v}
    assert differ == {}
    assert {"pytest", "playwright", "ruff", "uv"}.isdisjoint(runtime_pins)


def test_setup_and_image_install_the_locks_with_hashes():
    setup = (ROOT / "scripts" / "setup").read_text()
    assert "LOCK=requirements/dev.lock" in setup
    assert re.search(r"pip install .*--require-hashes -r \"\$LOCK\"", setup)
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert re.search(r"pip install .*--require-hashes -r requirements/runtime\.lock", dockerfile)
    assert re.search(r"pip install .*--no-deps", dockerfile)


@pytest.mark.skipif(not Path("/proc/locks").exists(), reason="reads /proc/locks")
def test_setup_waits_for_the_package_lock_and_says_who_holds_it(tmp_path):
    # fcntl locks are per process: another process must hold it for /proc/locks to name
    # it; the holder keeps it until told on its standard input, so no step of this test
    # depends on how fast the machine is
    lock = tmp_path / "lock-frontend"
    lock.touch()
    holder = subprocess.Popen([sys.executable, "-c",
                               "import fcntl, sys\n"
                               f"f = open({str(lock)!r}, 'w')\n"
                               "fcntl.lockf(f, fcntl.LOCK_EX)\n"
                               "print('held', flush=True)\n"
                               "sys.stdin.readline()\n"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    setup = [str(ROOT / "scripts" / "setup"), "dpkg-lock"]
    try:
        assert holder.stdout.readline().strip() == "held"
        env = dict(os.environ, TALUS_DPKG_LOCK_FILES=str(lock), TALUS_DPKG_LOCK_WAIT="1")
        refused = subprocess.run(setup, env=env, capture_output=True, text=True, timeout=30)
        assert refused.returncode == 1
        assert f"held by pid {holder.pid}" in refused.stdout
        assert "still taken after 1 s" in refused.stderr
        assert "scripts/setup dpkg-lock" in refused.stderr  # the step to rerun

        env["TALUS_DPKG_LOCK_WAIT"] = "60"
        waiting = subprocess.Popen(setup, env=env, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True)
        first = waiting.stdout.readline()               # it has seen the lock taken ...
        assert "waiting up to 60 s" in first and f"pid {holder.pid}" in first
        holder.stdin.write("release\n")                # ... and goes on once it is free
        holder.stdin.flush()
        out, err = waiting.communicate(timeout=90)
        assert waiting.returncode == 0, err
        assert "the package lock is free after" in out
    finally:
        holder.kill()
        holder.wait()


def test_setup_refuses_an_unknown_step():
    done = subprocess.run([str(ROOT / "scripts" / "setup"), "no-such-step"],
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2
    assert "no step 'no-such-step'" in done.stderr
