"""Who may put and read what on a secure ARCAS bus: Zenoh access control, one subject per certificate.

Every process on a secure bus opens its session over mutual TLS with a certificate from the site CA
(``arcas certs init``); the router names it by the certificate's common name: a service's name, or
``operator`` for the tools and views. Each service may put only its own outputs and read only its
inputs; ``operator`` reads everything and writes nothing; anyone else is denied. The rules are
written from the router's side: a client's put or declaration is *ingress*, what the router sends
it is *egress*. ``config/zenoh-router-secure.json5`` is this table as shipped (the tests check the
two agree); ``python -m arcas.acl`` prints it.
"""

from __future__ import annotations

import json
from typing import Any

from services import SERVICE_NAMES

S = "arcas/*"  # any site

# service -> (what it puts, what it subscribes to), as key expressions
FLOWS: dict[str, tuple[list[str], list[str]]] = {
    "lidar_ingest": ([f"{S}/lidar/*/packets", f"{S}/lidar/*/cloud"], []),
    "detector": ([f"{S}/detections/*"], [f"{S}/lidar/*/cloud", f"{S}/tracks"]),
    "tracker": ([f"{S}/tracks"], [f"{S}/detections/*"]),
    "paths": ([f"{S}/paths"], [f"{S}/tracks"]),
    "calibration": (
        [f"{S}/headsets/*/transform"],
        [f"{S}/tracks", f"{S}/headsets/*/pose", f"{S}/headsets/*/calibrate"],
    ),
    "multi_headset_sync": (
        [f"{S}/groups/*/poses/*", f"{S}/groups/*/transforms/*"],
        [f"{S}/headsets/*/pose", f"{S}/headsets/*/transform", f"{S}/groups/*/commands/*"],
    ),
    "hazards": (
        [f"{S}/hazards", f"{S}/headsets/*/hazards"],
        [
            f"{S}/tracks",
            f"{S}/paths",
            f"{S}/headsets/*/pose",
            f"{S}/headsets/*/transform",
            f"{S}/groups/*/transforms/*",
            f"{S}/groups/*/commands/*",
            f"{S}/groups/*/poses/*",
        ],
    ),
    "tcp_gateway": (
        [f"{S}/headsets/*/pose", f"{S}/headsets/*/calibrate", f"{S}/groups/*/commands/*"],
        [f"{S}/hazards", f"{S}/headsets/*/transform"],
    ),
    # A viewer: reads what it shows, puts nothing, and asks every service for its status.
    "foxglove": (
        [],
        [
            f"{S}/detections/*",
            f"{S}/tracks",
            f"{S}/hazards",
            f"{S}/headsets/*/pose",
            f"{S}/headsets/*/transform",
            f"{S}/headsets/*/calibrate",
            f"{S}/groups/*/poses/*",
            f"{S}/groups/*/transforms/*",
            f"{S}/groups/*/commands/*",
        ],
    ),
    # The web view: what its page draws, nothing put.
    "web": (
        [],
        [f"{S}/tracks", f"{S}/paths", f"{S}/hazards", f"{S}/headsets/*/pose", f"{S}/headsets/*/transform"],
    ),
}
# Services that ask other services for their status (a query out, the replies back).
ASKS_STATUS = {"foxglove", "web"}
# Services that ask who is alive (a liveliness query out, the tokens back), as arcas status does.
ASKS_ALIVE = {"web"}
# Queryables beside the status: (who answers, who asks, key).
LATEST = [("lidar_ingest", ("foxglove", "web"), f"{S}/lidar/*/latest")]
OPERATOR = "operator"
EVERYTHING = "arcas/**"


def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": keys}


def access_control() -> dict[str, Any]:
    """The router's ``access_control`` section."""
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for service in SERVICE_NAMES:
        puts, reads = FLOWS[service]
        own = [f"{S}/alive/{service}/*"]
        status = [f"{S}/status/{service}/*"]
        mine = [_rule(f"{service}_puts", "ingress", ["put"], puts)] if puts else []
        mine += [
            # A publisher sends only once it knows a subscriber matches: it must hear of subscriptions.
            _rule(f"{service}_hears_subscribers", "egress", ["declare_subscriber"], [EVERYTHING]),
            _rule(f"{service}_alive", "ingress", ["liveliness_token"], own),
            _rule(f"{service}_serves_status", "ingress", ["declare_queryable", "reply"], status),
            # A query is checked by its selector (``arcas/site/status/**`` from a tool), not by the
            # queryable's key; only the status queryable exists to answer it.
            _rule(f"{service}_is_asked_status", "egress", ["query"], [EVERYTHING]),
        ]
        if service in ASKS_STATUS:
            mine += [
                _rule(f"{service}_asks_status", "ingress", ["query"], [f"{S}/status/**"]),
                _rule(f"{service}_is_answered", "egress", ["reply"], [f"{S}/status/**"]),
            ]
        if service in ASKS_ALIVE:
            mine += [
                _rule(f"{service}_asks_alive", "ingress", ["liveliness_query"], [f"{S}/alive/**"]),
                _rule(f"{service}_is_told_alive", "egress", ["liveliness_token", "reply"], [f"{S}/alive/**"]),
            ]
        for answers, askers, key in LATEST:
            if service == answers:
                mine += [
                    _rule(f"{service}_serves_latest", "ingress", ["declare_queryable", "reply"], [key]),
                    _rule(f"{service}_is_asked_latest", "egress", ["query"], [key]),
                ]
            if service in askers:
                mine += [
                    _rule(f"{service}_asks_latest", "ingress", ["query"], [key]),
                    _rule(f"{service}_is_answered_latest", "egress", ["reply"], [key]),
                ]
        if reads:
            mine += [
                _rule(f"{service}_subscribes", "ingress", ["declare_subscriber"], reads),
                _rule(f"{service}_receives", "egress", ["put"], reads),
            ]
        rules += mine
        policies.append({"rules": [r["id"] for r in mine], "subjects": [service]})
    # operator: reads every message, status and liveliness; puts nothing
    looks = [
        _rule(
            "operator_subscribes",
            "ingress",
            ["declare_subscriber", "declare_liveliness_subscriber"],
            [EVERYTHING],
        ),
        _rule("operator_receives", "egress", ["put", "delete", "liveliness_token"], [EVERYTHING]),
        _rule("operator_asks", "ingress", ["query", "liveliness_query"], [EVERYTHING]),
        _rule("operator_is_answered", "egress", ["reply"], [EVERYTHING]),
        _rule("operator_hears_queryables", "egress", ["declare_queryable"], [EVERYTHING]),
    ]
    rules += looks
    policies.append({"rules": [r["id"] for r in looks], "subjects": [OPERATOR]})
    subjects = [{"id": name, "cert_common_names": [name]} for name in (*SERVICE_NAMES, OPERATOR)]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config() -> dict[str, Any]:
    """The secure router's whole config but its TLS files (``arcas router --secure DIR`` adds those)."""
    return {
        "mode": "router",
        "listen": {"endpoints": ["tls/0.0.0.0:7447"]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "access_control": access_control(),
    }


HEADER = (
    "// Zenoh router config of a secure ARCAS site: mutual TLS and access control by certificate\n"
    "// common name. Written by arcas/acl.py (python -m arcas.acl > config/zenoh-router-secure.json5).\n"
    "// `arcas router --secure DIR` adds the TLS files of `arcas certs init DIR`.\n"
)


def main() -> int:
    print(HEADER + json.dumps(router_config(), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
