"""Does this Python environment hold exactly the versions of a lock file?

``scripts/setup`` installs ``requirements/dev.lock`` (every package of the project's
dependency tree, pinned with its hashes); ``scripts/check`` runs this first, so a suite
that passes says which versions it passed with. It reads the lock's ``name==version``
lines, keeps those whose environment marker holds for this interpreter (the lock is
resolved for every platform and for Python 3.11 and later, so a few packages have one pin
per Python), and compares each with what ``importlib.metadata`` finds installed.

    python scripts/lockcheck.py                      # the running Python against dev.lock
    python scripts/lockcheck.py --lock requirements/runtime.lock
    python scripts/lockcheck.py --diff OLD.lock NEW.lock   # what a refresh would change

Exit status 0 when every locked package is installed at its locked version, 1 when one
is missing or at another version (each named, with the command that mends it), 2 when
the lock cannot be read. Packages installed beside the lock (a profiler a developer
added by hand) are listed but do not fail the check: they change no locked version.

``TALUS_LOCK_FILE`` names another lock (the newest-versions check points it at the lock
a refresh would write, so the same suite runs against that one).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_LOCK = ROOT / "requirements" / "dev.lock"
PROJECT = "talus"

# "name==version" or "name==version ; marker", then the line continues with its hashes.
_PIN = re.compile(r"^(?P<name>[A-Za-z0-9][A-Za-z0-9._-]*)==(?P<version>[^\s;\\]+)"
                  r"\s*(?:;\s*(?P<marker>[^\\]+?))?\s*\\?\s*$")


class LockError(ValueError):
    """A lock file that cannot be read as ``name==version [; marker]`` pins."""


def normalize(name: str) -> str:
    """PEP 503's normal form: ``Fhir.Resources`` and ``fhir-resources`` are one package."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _marker_holds(marker: str | None) -> bool:
    if not marker:
        return True
    from packaging.markers import Marker  # in the lock itself; imported only when needed

    return Marker(marker).evaluate()


def read_lock(path: Path, *, this_python_only: bool = True) -> dict[str, str]:
    """The lock's pins as {normalized name: version}, for this interpreter by default."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise LockError(f"cannot read the lock {path}: {exc.strerror}") from exc
    pins: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line or line[0] in " #\t-":
            continue  # hashes, "# via" comments and options
        match = _PIN.match(line)
        if match is None:
            raise LockError(f"{path}:{number}: not a 'name==version' pin: {line.strip()!r}")
        if this_python_only and not _marker_holds(match["marker"]):
            continue
        name = normalize(match["name"])
        if this_python_only and name in pins and pins[name] != match["version"]:
            raise LockError(f"{path}:{number}: two pins of {name} hold for this Python")
        pins.setdefault(name, match["version"])
    if not pins:
        raise LockError(f"{path} pins no package")
    return pins


def installed() -> dict[str, str]:
    """Every distribution this interpreter can import, {normalized name: version}."""
    found: dict[str, str] = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if name:
            found.setdefault(normalize(name), dist.version)
    return found


def compare(locked: dict[str, str], present: dict[str, str]) -> tuple[list[str], list[str]]:
    """(problems, extras): a line per locked package missing or at another version, and
    the names installed that the lock does not hold."""
    problems = []
    for name, version in sorted(locked.items()):
        have = present.get(name)
        if have is None:
            problems.append(f"{name}: locked {version}, not installed")
        elif have != version:
            problems.append(f"{name}: locked {version}, installed {have}")
    extras = sorted(set(present) - set(locked) - {PROJECT})
    return problems, extras


def diff(old: dict[str, str], new: dict[str, str]) -> list[str]:
    """What moving from one lock to another changes, a line per package."""
    lines = []
    for name in sorted(set(old) | set(new)):
        before, after = old.get(name), new.get(name)
        if before != after:
            lines.append(f"  {name:28s} {before or '-':>14s} -> {after or '-'}")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lock", type=Path,
                        default=Path(os.environ.get("TALUS_LOCK_FILE") or DEFAULT_LOCK))
    parser.add_argument("--diff", nargs=2, type=Path, metavar=("OLD", "NEW"),
                        help="print what moving from lock OLD to lock NEW changes")
    args = parser.parse_args(argv)
    try:
        if args.diff:
            lines = diff(read_lock(args.diff[0]), read_lock(args.diff[1]))
            print(f"{len(lines)} package(s) differ between {args.diff[0]} and {args.diff[1]}")
            print("\n".join(lines))
            return 0
        locked = read_lock(args.lock)
    except LockError as exc:
        print(f"lock check: {exc}", file=sys.stderr)
        return 2
    problems, extras = compare(locked, installed())
    where = sys.prefix
    if problems:
        print(f"lock check: {len(problems)} of {len(locked)} locked package(s) differ in "
              f"{where} from {args.lock}:", file=sys.stderr)
        for line in problems:
            print(f"  {line}", file=sys.stderr)
        print("  scripts/setup installs the locked versions (it is safe to run again).",
              file=sys.stderr)
        return 1
    print(f"lock check: {len(locked)} packages in {where} at the versions of {args.lock.name}")
    if extras:
        print(f"lock check: installed beside the lock (not checked): {', '.join(extras)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
