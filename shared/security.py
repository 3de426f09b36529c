"""Secure mode of the bus: who is who (certificate identities), who may publish what (the access
control table), and the Zenoh settings that enforce both. Pure: no sessions, no files opened, no
clocks; shared/bus.py applies what this module returns, tools/certs.py issues the certificates.

Every service is a Zenoh client of the router over mutually authenticated TLS, so every message
crosses the router and the router alone applies the rules (peers would talk past its filters,
eclipse-zenoh/zenoh#2137). An identity is a certificate's common name (`cert_common_names`), and
a message passes only by an explicit rule (`default_permission = "deny"`); the rules in words:
README, Secure mode.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from shared import nodes, rmw
from shared.topics import Topic

if TYPE_CHECKING:
    from shared.config import BusConfig

# The services that run under their own certificate (the router and every node of shared/nodes.py).
# Any other session (the goal, estop, view, demo, wall and play tools, tests) runs as TOOLS unless
# told otherwise.
SERVICES: tuple[str, ...] = ("router",) + tuple(n.name for n in nodes.NODES)
TOOLS = "tools"
# signed by the CA, so it may connect and listen, but it has no publish permission at all: what
# any other holder of a CA-signed certificate without a role in this table gets
STRANGER = "stranger"
IDENTITIES: tuple[str, ...] = SERVICES + (TOOLS, STRANGER)

# Who may put on which topic: each node what the table says it publishes (the sim and the servo
# bridge speak the same topics: the controller cannot tell them apart); the operator's tools the
# e-stop (and calls of the planner's actions), and nothing on the control path.
PUBLISH: dict[str, tuple[Topic, ...]] = {"router": ()} | {n.name: n.publishes for n in nodes.NODES} | {
    TOOLS: nodes.TOOLS_PUBLISH, STRANGER: ()}

# ACL message kinds (zenoh 1.x access_control "messages")
_READ = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_FORWARD = ["put", "delete", "reply", "liveliness_token", "query", "declare_queryable"]
_SERVE = ["declare_queryable", "reply"]
# a transient-local publisher (zenoh's advanced publisher) keeps its history under <key>/@adv/...:
# a queryable there for late joiners, a token that announces it, heartbeats; `**` never matches an
# @-chunk, so these keys are named on their own
_LATCHED = ["put", "declare_queryable", "reply", "liveliness_token"]


def _keys(bus: BusConfig, topic: Topic) -> str:
    return rmw.data_key(bus.domain_id, rmw.resolve(bus.namespace, topic.key), topic.type_name, topic.type_hash)


def _served(identity: str) -> tuple[list[Topic], list[Topic], list[Topic]]:
    """(topics it puts on, services it serves, services it calls) of an identity."""
    node = nodes.BY_NAME.get(identity)
    if node is None:
        calls = nodes.TOOLS_CALL if identity == TOOLS else ()
        return list(PUBLISH[identity]), [], [s for a in calls for s in a.services]
    puts = list(PUBLISH[identity]) + [t for a in node.actions for t in a.published]
    return puts, [s for a in node.actions for s in a.services], [s for a in node.action_clients for s in a.services]


def identity_for(service: str) -> str:
    """The certificate a session named `service` presents: its own for a service, else the tools'."""
    return service if service in SERVICES else TOOLS


@dataclass(frozen=True)
class TlsFiles:
    """The PEM files one identity needs: the CA to check the other side, its certificate and key."""
    ca: Path
    cert: Path
    key: Path


def cert_paths(directory: Path, identity: str) -> tuple[Path, Path]:
    """Where tools/certs.py writes an identity's certificate and private key."""
    return directory / f"{identity}.pem", directory / f"{identity}.key"


def acl(bus: BusConfig) -> dict[str, Any]:
    """The router's `access_control` section for a bus's domain and namespace (see the module docstring)."""
    d, ns = bus.domain_id, bus.namespace
    data = "/".join(p for p in (str(d), ns.lstrip("/"), "**") if p)
    history = data + "/@adv/**"
    graph = f"{rmw.LIVELINESS_ROOT}/{d}/**"
    rules: list[dict[str, Any]] = [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"], "messages": _READ,
         "key_exprs": [data, graph, history]},
        {"id": "forward", "permission": "allow", "flows": ["egress"], "messages": _FORWARD,
         "key_exprs": [data, graph, history]},
        # a late subscriber asks a transient-local publisher for what it missed
        {"id": "history", "permission": "allow", "flows": ["ingress"], "messages": ["query"], "key_exprs": [history]},
        # granted per identity below, so a CA-signed certificate with a name outside the table can
        # declare no token at all (there is no "every name but these" subject to deny it with)
        {"id": "tokens", "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
         "key_exprs": [graph]},
    ]
    subjects: list[dict[str, Any]] = [{"id": "any-ca-signed"}]   # no property: every (mTLS) transport
    policies: list[dict[str, Any]] = [{"id": "everyone", "rules": ["read", "forward", "history"],
                                       "subjects": ["any-ca-signed"]}]
    for identity in PUBLISH:
        subjects.append({"id": f"cn-{identity}", "cert_common_names": [identity]})
        own: list[str] = ["tokens"]
        puts, serves, calls = _served(identity)
        latched = [t for t in puts if t.qos.durability == "transient_local"]
        for rid, messages, keys in ((f"put-{identity}", ["put"], [_keys(bus, t) for t in puts]),
                                    (f"serve-{identity}", _SERVE, [_keys(bus, t) for t in serves]),
                                    (f"call-{identity}", ["query"], [_keys(bus, t) for t in calls]),
                                    (f"latched-{identity}", _LATCHED, [_keys(bus, t) + "/@adv/**" for t in latched])):
            if keys:
                rules.append({"id": rid, "permission": "allow", "flows": ["ingress"], "messages": messages,
                              "key_exprs": keys})
                own.append(rid)
        # explicit deny beats explicit allow: no identity may pose as a node it is not (the sim
        # holds when the controller's token goes; a forged token would hide that)
        others = [rmw.graph_key(d, ns, node=s) for s in SERVICES if s not in (identity, "router")]
        rules.append({"id": f"no-forged-tokens-{identity}", "permission": "deny", "flows": ["ingress"],
                      "messages": ["liveliness_token"], "key_exprs": others})
        own.append(f"no-forged-tokens-{identity}")
        policies.append({"id": f"role-{identity}", "rules": own, "subjects": [f"cn-{identity}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def zenoh_settings(files: TlsFiles, *, router: bool, bus: BusConfig, access_control: bool,
                   connect_timeout_ms: int) -> dict[str, Any]:
    """Config paths -> values that turn a session into a secure one (applied after the plain ones)."""
    tls: dict[str, Any] = {"root_ca_certificate": str(files.ca), "enable_mtls": True,
                           "verify_name_on_connect": True}
    if router:
        tls |= {"listen_certificate": str(files.cert), "listen_private_key": str(files.key)}
    else:
        tls |= {"connect_certificate": str(files.cert), "connect_private_key": str(files.key)}
    out: dict[str, Any] = {"transport/link/protocols": ["tls"]}
    out |= {f"transport/link/tls/{k}": v for k, v in tls.items()}
    if router:
        if access_control:
            out["access_control"] = acl(bus)
    else:
        # a client does not retry by default: it fails at once when the router is not up yet;
        # services start in any order, so it keeps trying as long as a peer would be waited for
        out["connect/timeout_ms"] = connect_timeout_ms
        # and soon after it is up (the default first retry is after 1 s, then 2 s, 4 s)
        out["connect/retry"] = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}
    return out
