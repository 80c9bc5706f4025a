"""The Zenoh router's access control, generated from the identities of
:mod:`server.live.transport.pki`.

One rule set, written by Talus, never by hand: every Talus component joins one router
as a Zenoh *client* over mutual TLS, and the router checks each message against the
sender's certificate CN (``cert_common_names``). The enforcement point has to be the
router: peers that meet by gossip talk to each other directly, past any router.
``default_permission`` is ``deny``, so what is not granted below is refused:

- ``robot:ID`` (and ``bridge:ID``) *writes* ``talus/robots/ID/{samples,controller,alive}``
  and *serves* ``talus/robots/ID/command``; it reads nothing;
- ``worker:*`` *reads* robots' samples, controller, alive, status, estimates, alerts and
  ``talus/workers/**``; *writes* ``talus/robots/*/{estimates,estimates2,status,alerts}``
  and ``talus/workers/**`` (its liveliness, its status and its hand-over messages);
- ``api:*`` *reads* the same as the workers and *queries* ``talus/robots/*/command``; it
  is the only identity that may;
- ``router:*`` (another router joined to this one) passes everything under
  ``talus/**`` both ways: routers are the plane itself, and each applies these rules to
  its own clients;
- any other certificate, or none, gets nothing (without a certificate of this CA the
  TLS handshake itself fails).

Zenoh filters each message type on the face it enters (``ingress``) and on the face it
leaves by (``egress``). A *writer* may send puts, deletes, liveliness tokens, queryables
(the advanced publisher's cache) and replies; subscriptions and queries reach it. A
*reader* may send subscriptions and queries; data, tokens and replies reach it. A
*server* may send a queryable and replies; queries reach it. A *querier* may send
queries; replies reach it. Each key ``K`` is granted as ``K/**`` (``K`` itself and below)
and ``K/@adv/**``: the advanced publisher's liveliness token and cache queryable live on
``K/@adv/pub/...``, and a chunk that starts with ``@`` is matched by no wildcard, only by
itself.

What reaches a writer or a server (subscriptions, queries) is granted on ``talus/**``
(and ``talus/**/@adv/**``): a
subscription ``talus/robots/*/controller`` is wider than robot-1's own keys, and a client
sends only what a subscriber it knows of matches, so robot-1 must hear of it. That tells
robot-1 what others listen to, never what they publish; a query reaches only the
queryables a robot could declare, its own.
"""

from __future__ import annotations

from collections.abc import Iterable

from server.live.transport.pki import Identity

ROBOT_OWN = ("samples", "controller", "alive")
WORKER_WRITES = ("estimates", "estimates2", "status", "alerts")
READS = ("samples", "controller", "alive", "status", "estimates", "estimates2", "alerts")

WRITER_IN = ["put", "delete", "liveliness_token", "declare_queryable", "reply"]
WRITER_OUT = ["declare_subscriber", "declare_liveliness_subscriber", "query",
              "liveliness_query"]
READER_IN = ["declare_subscriber", "declare_liveliness_subscriber", "query",
             "liveliness_query"]
READER_OUT = ["put", "delete", "liveliness_token", "declare_queryable", "reply"]
SERVER_IN = ["declare_queryable", "reply"]
SERVER_OUT = ["query"]
QUERIER_IN = ["query"]
QUERIER_OUT = ["reply", "declare_queryable"]


def _keys(robot: str, topics: Iterable[str]) -> list[str]:
    return [k for t in topics for k in (f"talus/robots/{robot}/{t}/**",
                                        f"talus/robots/{robot}/{t}/@adv/**")]


def _pair(rules: list, rid: str, keys: list[str], ingress: list[str], egress: list[str],
          egress_keys: list[str] | None = None) -> list[str]:
    rules.append({"id": f"{rid}-in", "permission": "allow", "flows": ["ingress"],
                  "messages": ingress, "key_exprs": keys})
    rules.append({"id": f"{rid}-out", "permission": "allow", "flows": ["egress"],
                  "messages": egress, "key_exprs": egress_keys or keys})
    return [f"{rid}-in", f"{rid}-out"]


def access_control(idents: Iterable[Identity]) -> dict:
    """The ``access_control`` section for these identities (module docstring)."""
    idents = list(idents)
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []
    workers = ["talus/workers/**", "talus/workers/**/@adv/**"]
    reads = _keys("*", READS) + workers
    heard = ["talus/**", "talus/**/@adv/**"]
    shared = {
        "worker": (_pair(rules, "worker-writes", _keys("*", WORKER_WRITES)
                         + workers, WRITER_IN, WRITER_OUT, heard)
                   + _pair(rules, "worker-reads", reads, READER_IN, READER_OUT)),
        "api": (_pair(rules, "api-reads", reads, READER_IN, READER_OUT)
                + _pair(rules, "api-commands", _keys("*", ["command"]), QUERIER_IN,
                        QUERIER_OUT)),
    }
    every = sorted(set(WRITER_IN + WRITER_OUT + READER_IN + READER_OUT))
    shared["router"] = _pair(rules, "router-links", heard, every, every)
    for kind in ("worker", "api", "router"):
        cns = sorted(i.cn for i in idents if i.kind == kind)
        if cns:
            subjects.append({"id": f"{kind}s", "cert_common_names": cns})
            policies.append({"id": f"{kind}s", "rules": shared[kind], "subjects": [f"{kind}s"]})
    robots = sorted({i.name for i in idents if i.kind in ("robot", "bridge")})
    for rid in robots:
        tag = f"robot-{rid}"
        own = (_pair(rules, f"{tag}-writes", _keys(rid, ROBOT_OWN), WRITER_IN, WRITER_OUT,
                     heard)
               + _pair(rules, f"{tag}-serves", _keys(rid, ["command"]), SERVER_IN,
                       SERVER_OUT, heard))
        cns = sorted(i.cn for i in idents if i.kind in ("robot", "bridge") and i.name == rid)
        subjects.append({"id": tag, "cert_common_names": cns})
        policies.append({"id": tag, "rules": own, "subjects": [tag]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
