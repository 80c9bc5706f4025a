"""``talus health``: is the local ``talus serve`` up? Exit 0 if its ``/api/v1/health``
answers ok, 1 otherwise, with one line saying why.

It asks the address the running server recorded (:mod:`server.cli.listening`), so a
service started with ``--port 9000`` or ``--host 10.0.0.11`` is asked there; the
container's HEALTHCHECK runs it.

::

    talus health                        # the serve of $TALUS_RUNTIME_DIR or the data folder
    talus health --data-dir data
    talus health --url http://127.0.0.1:9000/api/v1/health
"""

from __future__ import annotations

import json
import sys

from server.cli.commands import _common

EXAMPLE = "talus health --data-dir data"


def register(sub) -> None:
    p = _common.add_parser(sub, "health", "check that the local talus serve answers its "
                                          "health endpoint (exit 0 ok, 1 not)", EXAMPLE)
    _common.add_data_dir(p)
    p.add_argument("--url", default=None,
                   help="ask this health URL instead of the address talus serve recorded")
    p.add_argument("--timeout", type=float, default=4.0, metavar="S",
                   help="seconds to wait for the answer (default 4)")
    p.set_defaults(func=run)


def _fail(msg: str) -> int:
    print(f"talus health: {msg}", file=sys.stderr)
    return 1


def _exists(path) -> bool:
    try:
        return path.is_file()
    except OSError:             # a runtime directory of another user's
        return False


def run(args) -> int:
    from server.cli import listening
    url, pid = args.url, None
    if url is None:
        paths = listening.record_paths(args.data_dir)
        if not paths:
            return _fail("no data folder and no TALUS_RUNTIME_DIR to find the server's "
                         "record in; pass --data-dir DIR or --url URL")
        path = next((p for p in paths if _exists(p)), None)
        if path is None:
            return _fail(f"no talus serve has recorded where it listens (in "
                         f"{' or '.join(map(str, paths))}): it is not running, still "
                         "starting, or uses another data folder or TALUS_RUNTIME_DIR")
        try:
            info = listening.read(path)
        except (OSError, ValueError) as exc:
            return _fail(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}")
        pid = info.get("pid")
        if listening.pid_alive(pid) is False:
            return _fail(f"the talus serve recorded in {path} (pid {pid}) is not running")
        url = info.get("url") or listening.health_url(str(info.get("host", "")), info["port"])
    if not url.startswith(("http://", "https://")):
        return _fail(f"{url!r} is not an http(s) URL")
    import urllib.error
    import urllib.request
    try:
        with urllib.request.urlopen(url, timeout=args.timeout) as r:   # noqa: S310 - http(s)
            status, body = r.status, r.read(4096)
    except urllib.error.HTTPError as exc:
        return _fail(f"{url} answered {exc.code} {exc.reason}")
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", None) or exc
        return _fail(f"no answer from {url} ({reason})")
    try:
        answer = json.loads(body)
    except ValueError:
        answer = None
    if status != 200 or not isinstance(answer, dict) or answer.get("status") != "ok":
        return _fail(f"{url} answered {status}, not ok: {body[:200]!r}")
    extra = f", pid {pid}" if pid is not None else ""
    print(f"talus health: ok ({url}{extra}; store {answer.get('store', '?')}, version "
          f"{answer.get('version', '?')})")
    return 0
