"""Who may use Talus: :mod:`~server.auth.passwords` (the password policy: length, breached
lists, a strength estimate), :mod:`~server.auth.security` (argon2 hashes, access tokens and
the role policy) and :mod:`~server.auth.throttle` (the login throttle per account and per
address)."""
