"""A data folder the process cannot write in is refused at start, in words (sessions/db.py):
which folder, which uid/gid the process runs as, who owns it and how to fix it, exit
non-zero and no traceback; not SQLite's "unable to open database file" later on.

Root writes anywhere, so as root the commands run with the capabilities that let it
(``CAP_DAC_OVERRIDE``, ``CAP_DAC_READ_SEARCH``, ``CAP_FOWNER``) dropped by ``setpriv``, or
the tests skip where that is not possible.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

ROOT = Path(__file__).resolve().parents[2]
CAPS = "-dac_override,-dac_read_search,-fowner"


def _unprivileged() -> list[str]:
    """The prefix that runs a command without root's right to write anywhere."""
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root without setpriv: root can write in any folder")
    prefix = [setpriv, "--bounding-set", CAPS, "--inh-caps", CAPS]
    probe = subprocess.run([*prefix, "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"running as root and setpriv cannot drop capabilities: {probe.stderr!r}")
    return prefix


def _talus(*args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TALUS_")}
    env.update(TALUS_SECRET_KEY="data-dir-test-" + "k" * 40,
               TALUS_ADMIN_PASSWORD="data-dir-test-Pw-58", PYTHONUNBUFFERED="1")
    return subprocess.run([*_unprivileged(), sys.executable, "-m", "server.cli", *args],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL)


def _assert_refused(proc: subprocess.CompletedProcess, folder: Path) -> str:
    err = proc.stderr
    assert proc.returncode != 0, err
    assert "Traceback" not in err and "unable to open database file" not in err, err
    assert f"{folder} is not writable by this process (uid {os.geteuid()}" in err, err
    assert f"gid {os.getegid()}" in err and "owned by uid" in err and "Fix:" in err, err
    return err


@pytest.fixture
def read_only(tmp_path):
    folder = tmp_path / "data"
    folder.mkdir()
    folder.chmod(0o500)
    yield folder
    folder.chmod(0o700)


@pytest.mark.parametrize("command", [
    ["serve"], ["serve", "--simulate"], ["worker", "--zenoh-insecure-lab-bench"],
], ids=["serve", "serve-simulate", "worker"])
def test_a_read_only_data_dir_is_refused_in_words(read_only, command):
    err = _assert_refused(_talus(*command, "--data-dir", str(read_only)), read_only)
    assert "mode 0500" in err and f"chmod u+rwx {read_only}" in err, err
    assert list(read_only.iterdir()) == []


def test_a_data_dir_that_cannot_be_made_names_its_parent(read_only):
    inner = read_only / "store"
    err = _assert_refused(_talus("serve", "--data-dir", str(inner)), read_only)
    assert f"cannot create the data folder {inner}: its parent {read_only}" in err, err


def test_a_data_dir_of_another_user_says_how_to_give_it_over(tmp_path):
    """The container's case: a volume owned by someone else than the service's user."""
    if os.geteuid() != 0:
        pytest.skip("making a folder of another user's needs root")
    folder = tmp_path / "data"
    folder.mkdir(mode=0o755)
    os.chown(folder, 10001, 10001)
    err = _assert_refused(_talus("serve", "--data-dir", str(folder)), folder)
    uid, gid = os.geteuid(), os.getegid()
    assert "owned by uid 10001" in err and f"chown {uid}:{gid} {folder}" in err, err
    assert f"podman unshare chown {uid}:{gid}" in err and "--user 10001:10001" in err, err


def test_a_store_file_it_cannot_write_is_refused_by_name(tmp_path):
    folder = tmp_path / "data"
    folder.mkdir(mode=0o700)
    store = folder / "talus.sqlite3"
    store.write_bytes(b"")
    store.chmod(0o400)
    err = _assert_refused(_talus("serve", "--data-dir", str(folder)), store)
    assert f"the store file {store}" in err, err
