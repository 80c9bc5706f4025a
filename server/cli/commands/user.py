"""``talus user``: manage accounts in the store (there is no default account).

::

    talus user add --username alice --role therapist --data-dir data   # password from stdin
    talus user list --data-dir data
    talus user disable --username alice --data-dir data

The password is read from standard input when it is not a terminal (one line), else
asked twice with getpass. It is never an argument (it would show in ``ps``).
"""

from __future__ import annotations

import getpass
import sys

from server.cli.commands import _common

EXAMPLE = "talus user add --username alice --role therapist --data-dir data < password.txt"


def register(sub) -> None:
    p = _common.add_parser(sub, "user", "manage user accounts (admin, therapist, clinician)",
                           EXAMPLE)
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])

    def store_opts(q):
        _common.add_data_dir(q)
        q.add_argument("--database-url", default=None,
                       help="PostgreSQL URL instead of the data folder (env TALUS_DATABASE_URL)")

    add = _common.add_parser(actions, "add", "add an account; the password comes from stdin "
                             "or a prompt", EXAMPLE)
    add.add_argument("--username", required=True)
    add.add_argument("--role", required=True, choices=("admin", "therapist", "clinician"))
    store_opts(add)
    add.set_defaults(func=run_add)

    ls = _common.add_parser(actions, "list", "list the accounts", "talus user list --data-dir data")
    store_opts(ls)
    ls.set_defaults(func=run_list)

    for name, flag in (("disable", True), ("enable", False)):
        q = _common.add_parser(actions, name, f"{name} an account",
                               f"talus user {name} --username alice --data-dir data")
        q.add_argument("--username", required=True)
        store_opts(q)
        q.set_defaults(func=run_disable, disabled=flag)


def _store(args):
    from sessions.store import open_store
    return open_store(data_dir=args.data_dir, database_url=args.database_url, recover=False)


def read_password(prompt: str = "password: ") -> str:
    """One line from a non-tty stdin, else a getpass prompt asked twice."""
    if not sys.stdin.isatty():
        line = sys.stdin.readline()
        return line.rstrip("\r\n")
    first = getpass.getpass(prompt)
    if getpass.getpass("again: ") != first:
        raise SystemExit("talus user: the passwords differ")
    return first


def run_add(args) -> int:
    from server.auth.passwords import PasswordPolicyError, check_password

    password = read_password(f"password for {args.username}: ")
    try:
        check_password(password, args.username)
    except PasswordPolicyError as exc:
        print(f"talus user: {exc}", file=sys.stderr)
        return 2
    from server.auth.security import hash_password
    from sessions.errors import StoreError

    try:
        store = _store(args)
        user = store.create_user(args.username, hash_password(password), args.role)
        store.audit(None, "create", f"user:{user['id']}", {"role": args.role, "via": "cli"})
    except StoreError as exc:
        print(f"talus user: {exc}", file=sys.stderr)
        return 2
    print(f"added {user['role']} {user['username']} (id {user['id']})")
    return 0


def run_list(args) -> int:
    for u in _store(args).list_users():
        state = "disabled" if u["disabled"] else "active"
        print(f"{u['id']}\t{u['username']}\t{u['role']}\t{state}")
    return 0


def run_disable(args) -> int:
    store = _store(args)
    found = store.user_credentials(args.username)
    if found is None:
        print(f"talus user: no user {args.username!r}", file=sys.stderr)
        return 2
    store.set_user_disabled(found[0]["id"], args.disabled)
    print(f"{'disabled' if args.disabled else 'enabled'} {args.username}")
    return 0
