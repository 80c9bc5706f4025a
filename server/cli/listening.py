"""Where a running ``talus serve`` listens, in a small file that ``talus health`` reads.

A health check that assumes port 8000 reads a service started with ``--port 9000`` as
down. So ``talus serve`` writes ``serve.json`` (its pid, the address it was given and the
port it bound, which differs from ``--port`` only for port 0) once its socket is bound,
and removes it at exit. The file goes to ``$TALUS_RUNTIME_DIR`` if set and writable (the
container sets it: a directory of the container's own, so that it is found whatever
``--data-dir`` says), else to the data folder; with neither (a ``--database-url`` with no
data folder) nothing is recorded and ``talus health`` needs ``--url``.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

FILENAME = "serve.json"
HEALTH_PATH = "/api/v1/health"


def record_paths(data_dir: str | os.PathLike | None) -> list[Path]:
    """Where the record may be, in the order it is tried: ``$TALUS_RUNTIME_DIR/serve.json``,
    then ``DATA_DIR/serve.json``."""
    roots = [os.environ.get("TALUS_RUNTIME_DIR"), data_dir]
    paths: list[Path] = []
    for root in roots:
        if root and (Path(root).expanduser() / FILENAME) not in paths:
            paths.append(Path(root).expanduser() / FILENAME)
    return paths


def write(path: Path, host: str, port: int) -> None:
    """Write the record atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps({"pid": os.getpid(), "host": host, "port": port,
                       "url": health_url(host, port)})
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".serve-", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text + "\n")
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def remove(path: Path) -> None:
    """Remove the record if it is still this process's (another serve may have taken it)."""
    try:
        if read(path).get("pid") == os.getpid():
            path.unlink()
    except (OSError, ValueError):
        pass


def read(path: Path) -> dict[str, Any]:
    """The record (OSError if there is none, ValueError if it is not one)."""
    info = json.loads(path.read_text())
    if not isinstance(info, dict) or not isinstance(info.get("port"), int):
        raise ValueError(f"{path} is not a talus serve record")
    return info


def health_url(host: str, port: int) -> str:
    """The health URL of a server bound to ``host``: a wildcard address is asked on
    loopback, which it includes."""
    if host in ("", "0.0.0.0"):
        host = "127.0.0.1"
    elif host == "::":
        host = "::1"
    if ":" in host:
        host = f"[{host}]"
    return f"http://{host}:{port}{HEALTH_PATH}"


def pid_alive(pid: Any) -> bool | None:
    """Whether process ``pid`` exists (None when that cannot be told)."""
    if not isinstance(pid, int) or pid <= 0:
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True             # another user's process
    except OSError:
        return None
    return True


def make_server(config, data_dir: str | os.PathLike | None):
    """A ``uvicorn.Server`` that writes the record once it listens, in the first of
    :func:`record_paths` it can write (a runtime directory that is not there or not this
    user's, under ``--read-only`` or ``--user``, leaves the data folder), or says on stderr
    that it could not: the service runs on, its health check will fail. Call its
    ``forget()`` when it returns."""
    import sys

    import uvicorn

    class RecordingServer(uvicorn.Server):
        recorded: Path | None = None

        async def startup(self, sockets=None) -> None:
            await super().startup(sockets=sockets)
            if not self.started:
                return
            port = self.config.port
            for server in getattr(self, "servers", []):
                for sock in server.sockets or ():
                    port = sock.getsockname()[1]    # the bound port (--port 0 picks one)
                    break
            errors = []
            for path in record_paths(data_dir):
                try:
                    write(path, self.config.host, port)
                except OSError as exc:
                    errors.append(f"{path.parent}: {exc.strerror}")
                    continue
                self.recorded = path
                return
            print("talus serve: cannot record where it listens (" + ("; ".join(errors) or
                  "no data folder and no TALUS_RUNTIME_DIR") + "): talus health needs --url",
                  file=sys.stderr)

        def forget(self) -> None:
            if self.recorded is not None:
                remove(self.recorded)

    return RecordingServer(config)
