"""The secure profile (``--secure DIR``): mutual TLS and a zenoh access control list.

Every link is TLS with client certificates, signed by the CA of ``DIR`` (written by
``deploy/secure/make-credentials.sh DIR``): one certificate per identity (:data:`IDENTITIES`),
whose common name is the identity. Every process enforces the same access control
(:func:`access_control`): ``default_permission: deny``; an identity may send only what
:data:`SENDS` lists for it; every identity may read. All processes are zenoh peers: a peer does
not forward between other peers, so each receiver checks the sender of every sample itself
(a router or a client in between would hide the sender behind its own certificate).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError

#: The loop's endpoint; the others listen on an ephemeral TLS port of loopback, where the
#: other peers reach them directly (zenoh's gossip tells them the port).
SECURE_ENDPOINT = "tls/127.0.0.1:7447"
SECURE_PEER_ENDPOINT = "tls/127.0.0.1:0"
IDENTITIES = ("loop", "mpc", "supervisor", "observer")
#: What each identity may send, by zenoh message kind, as keys under ``vicmpc/<robot>/``.
#: Everything else is denied; every identity may read everything (subscribe, liveliness).
SENDS: dict[str, dict[str, tuple[str, ...]]] = {
    "loop": {"put": ("state", "status/loop"), "declare_queryable": ("cmd/*",),
             "reply": ("cmd/*",), "liveliness_token": ("alive/loop",)},
    "mpc": {"put": ("gains", "status/mpc"), "declare_queryable": ("cmd/reset", "cmd/config"),
            "reply": ("cmd/reset", "cmd/config"), "query": ("cmd/settings",),
            "liveliness_token": ("alive/mpc",)},
    "supervisor": {"put": ("kref", "wrench", "status/supervisor"), "query": ("cmd/*",),
                   "liveliness_token": ("alive/supervisor",)},
    "observer": {},
}
READS = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
            "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")


def credentials(directory: Path, identity: str) -> dict[str, Path]:
    """The CA certificate and the identity's certificate and key in ``directory``.

    Raises:
        VicmpcError: a file is missing, naming it and the script that writes it.
    """
    files = {"ca": directory / "ca.pem", "cert": directory / identity / "cert.pem",
             "key": directory / identity / "key.pem"}
    for path in files.values():
        if not path.is_file():
            raise VicmpcError(f"--secure {directory}: {path} is missing; write the credentials "
                              f"with deploy/secure/make-credentials.sh {directory}")
    return {name: path.resolve() for name, path in files.items()}


def tls_settings(directory: Path, identity: str) -> dict:
    """``transport/link/tls``: mutual TLS, both directions with the identity's certificate,
    peers verified against the CA (and their certificate's host names)."""
    files = credentials(directory, identity)
    return {"root_ca_certificate": str(files["ca"]), "enable_mtls": True,
            "listen_private_key": str(files["key"]), "listen_certificate": str(files["cert"]),
            "connect_private_key": str(files["key"]),
            "connect_certificate": str(files["cert"]), "verify_name_on_connect": True}


def access_control(robot: str) -> dict:
    """The zenoh ACL every process of the secure profile enforces, on robot ``robot``'s keys.

    A remote is a subject by its certificate's common name. Ingress (what a remote may send
    us) is denied unless :data:`SENDS` allows it, or it only reads (:data:`READS`); egress is
    open, since every remote passed the CA and is itself policed where it receives.
    """
    keys = P.key(robot, "**")
    rules = [{"id": "egress", "permission": "allow", "flows": ["egress"],
              "messages": list(MESSAGES), "key_exprs": [keys]},
             {"id": "read", "permission": "allow", "flows": ["ingress"],
              "messages": list(READS), "key_exprs": [keys]}]
    policies = [{"id": "everyone", "rules": ["egress", "read"], "subjects": list(IDENTITIES)}]
    for identity, sends in SENDS.items():
        ids = []
        for message, names in sends.items():
            ids.append(f"{identity}-{message}")
            rules.append({"id": ids[-1], "permission": "allow", "flows": ["ingress"],
                          "messages": [message],
                          "key_exprs": [P.key(robot, name) for name in names]})
        if ids:
            policies.append({"id": identity, "rules": ids, "subjects": [identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": i, "cert_common_names": [i]} for i in IDENTITIES],
            "policies": policies}


def _endpoints(config: zenoh.Config, kind: str) -> list[str] | None:
    """The listen or connect endpoints, None where zenoh's per-mode defaults apply."""
    endpoints = json.loads(config.get_json(f"{kind}/endpoints"))
    if isinstance(endpoints, list):
        return endpoints
    if endpoints == json.loads(zenoh.Config().get_json(f"{kind}/endpoints")):
        return None
    return sum(endpoints.values(), [])


def secure_profile(config: zenoh.Config, args: argparse.Namespace, listens_by_default: bool,
                   plain_default: str) -> None:
    """Make ``config`` the secure profile: TLS links only, mutual TLS as ``args.identity``
    with the credentials in ``args.secure``, the ACL on ``args.robot``'s keys.

    Endpoints the flags did not name become TLS ones: ``plain_default`` (the embedded
    default) becomes :data:`SECURE_ENDPOINT`, an unset listen the loop's
    :data:`SECURE_ENDPOINT` or, for the others, :data:`SECURE_PEER_ENDPOINT`, and an empty
    connect of a non-listener :data:`SECURE_ENDPOINT`.

    Raises:
        VicmpcError: missing credentials, a non-TLS endpoint, or a mode other than peer
            (a router or a client would forward for others, so the ACL could not tell who
            sent a sample).
    """
    if json.loads(config.get_json("mode")) not in (None, "peer"):
        raise VicmpcError("--secure runs every process as a zenoh peer: drop --mode "
                          "client/router (or the mode in --config)")
    named = set(args.listen) | set(args.connect)
    for kind in ("listen", "connect"):
        endpoints = _endpoints(config, kind)
        if endpoints is None or (not endpoints and kind == "connect" and not listens_by_default):
            own = SECURE_ENDPOINT if listens_by_default or kind == "connect" else \
                SECURE_PEER_ENDPOINT
            endpoints = [own]
        endpoints = [SECURE_ENDPOINT if e == plain_default and e not in named else e
                     for e in endpoints]
        plain = [e for e in endpoints if not str(e).startswith("tls/")]
        if plain:
            raise VicmpcError(f"--secure speaks TLS only: {kind} endpoints {plain} must be "
                              "tls/HOST:PORT")
        config.insert_json5(f"{kind}/endpoints", json.dumps(endpoints))
    config.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    tls = tls_settings(Path(args.secure), args.identity)
    config.insert_json5("transport/link/tls", json.dumps(tls))
    config.insert_json5("access_control", json.dumps(access_control(args.robot)))
