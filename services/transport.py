"""Zenoh sessions for the services: configuration flags in zenoh's own style, and checks.

The embedded default needs nothing installed or configured: every process is a zenoh *peer*
with multicast scouting off; the loop listens on ``tcp/127.0.0.1:7447`` and every other
process connects to it. Any zenoh client joins with ``connect: tcp/127.0.0.1:7447``.
``--config FILE`` loads a zenoh JSON5 configuration instead (see ``deploy/zenoh/``);
``--mode``, ``--connect`` and ``--listen`` override it. The flags describe the whole system
and every service takes the same ones (:func:`service_endpoints`).

``--secure DIR`` turns it into the secure profile (:mod:`.security`): mutual TLS as
``--identity`` and the access control.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
import time
from pathlib import Path

import msgpack
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError

from .security import IDENTITIES, secure_profile

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
_ROBOT_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
_IP_PORT = re.compile(r"(?:tcp|udp|tls|quic|ws)/.+:(\d+)(?:#.*)?")


def robot_id(value: str) -> str:
    """A robot id is one key chunk: letters, digits, '_' and '-' (no '/', '*', '$')."""
    if not _ROBOT_ID.fullmatch(value):
        raise argparse.ArgumentTypeError(
            f"{value!r} is not a robot id: use 1-64 letters, digits, '_' or '-'")
    return value


def endpoint(value: str) -> str:
    """A zenoh endpoint PROTOCOL/ADDRESS (an IP protocol's port within 0..65535)."""
    protocol, _, address = value.partition("/")
    port = _IP_PORT.fullmatch(value)
    if not (protocol and address) or (port and int(port[1]) > 65535):
        raise argparse.ArgumentTypeError(
            f"{value!r} is not a zenoh endpoint: give PROTOCOL/ADDRESS, e.g. {DEFAULT_ENDPOINT}")
    return value


def add_zenoh_arguments(parser: argparse.ArgumentParser, identity: str = "supervisor") -> None:
    """--robot, --config, --mode, --connect, --listen, --secure, --identity (default
    ``identity``: the process's own)."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--robot", default="fr3", type=robot_id,
                       help="robot id in the keys (default fr3)")
    group.add_argument("--config", help="zenoh JSON5 configuration file")
    group.add_argument("--mode", choices=("peer", "client", "router"),
                       help="zenoh mode (default peer)")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                       help=f"endpoint to connect to, e.g. {DEFAULT_ENDPOINT} (repeatable)")
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                       help="endpoint to listen on (repeatable)")
    group.add_argument("--secure", metavar="DIR",
                       help="secure profile: mutual TLS with the credentials in DIR "
                            "(deploy/secure/make-credentials.sh DIR) and access control")
    group.add_argument("--identity", choices=IDENTITIES, default=identity,
                       help=f"whose credentials --secure uses (default {identity})")


def make_config(args: argparse.Namespace, listens_by_default: bool) -> zenoh.Config:
    """The zenoh configuration of one service from the flags every service is given alike.

    ``listens_by_default``: this service is the listener of a peer-to-peer system (the loop,
    and the router); see :func:`service_endpoints`.
    """
    config = zenoh.Config.from_file(args.config) if args.config else _embedded_default()
    if args.mode:
        config.insert_json5("mode", json.dumps(args.mode))
    mode = json.loads(config.get_json("mode"))
    listen, connect = service_endpoints(args, listens_by_default and mode != "client")
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    if args.secure:
        secure_profile(config, args, listens_by_default, DEFAULT_ENDPOINT)
    return config


def _embedded_default() -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("scouting/multicast/enabled", "false")
    # zenoh's shared memory off (so in every file of deploy/zenoh/ too): with it on, the first
    # message above 3072 bytes a process puts, queries or replies has it allocate a 16 MiB
    # pool in /dev/shm, which every peer it reaches maps as well. Ours are a few kB (a plan of
    # N = 30 passes the threshold once its sequence numbers take four bytes, a settings reply
    # at a few schedules), so each service's RSS stepped up by 16 MiB per pool at a moment
    # set by the traffic, minutes into a run, instead of once at start-up.
    config.insert_json5("transport/shared_memory/enabled", "false")
    return config


def service_endpoints(args: argparse.Namespace, listener: bool) -> tuple[list[str], list[str]]:
    """Where one service listens and connects, as (listen, connect) endpoint lists.

    The flags describe the system, so ``vicmpc up`` gives every service the same ones: the
    listener binds ``--listen`` and the others connect to it; ``--connect`` is for every
    service (the listener skips its own endpoints); a client never listens. Without
    ``--config`` the endpoints default to :data:`DEFAULT_ENDPOINT`; with it, to the file's
    (an empty list leaves the file's value).
    """
    fallback = [] if args.config else [DEFAULT_ENDPOINT]
    if listener:
        listen = args.listen or fallback
        return listen, [e for e in args.connect if e not in listen]
    return [], args.connect or args.listen or fallback


def _one_line(exc: Exception) -> str:
    """A zenoh error on one line, without the location in zenoh's own sources."""
    return re.sub(r"\s+at \S+\.rs:\d+\.*$", "", " ".join(str(exc).split()))


def open_session(args: argparse.Namespace, listens_by_default: bool = False) -> zenoh.Session:
    """Open a session from the flags; exits with a clear message if zenoh refuses."""
    try:
        if args.config and not Path(args.config).is_file():
            raise VicmpcError(f"--config {args.config} is not a file: give a zenoh JSON5 file "
                              "(see deploy/zenoh/)")
        config = make_config(args, listens_by_default)
    except zenoh.ZError as exc:
        print(f"vicmpc: error: --config {args.config}: {_one_line(exc)}", file=sys.stderr)
        raise SystemExit(2) from None
    except VicmpcError as exc:
        print(f"vicmpc: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        print(f"vicmpc: cannot open a zenoh session: {_one_line(exc)}. Is another loop already "
              f"listening on the endpoint, or (client mode) is the router not reachable? "
              f"Check --listen/--connect/--config.", file=sys.stderr)
        raise SystemExit(2) from None


def has_peers(session: zenoh.Session) -> bool:
    """Whether the session reaches anybody (zenoh.open does not fail on refused links)."""
    info = session.info
    return bool(list(info.peers_zid()) or list(info.routers_zid()))


def wait_for_peers(session: zenoh.Session, timeout: float) -> bool:
    """Wait up to ``timeout`` seconds for a peer or router."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if has_peers(session):
            return True
        time.sleep(0.05)
    return has_peers(session)


def command_arguments(query: zenoh.Query) -> dict:
    """The msgpack map a cmd/<verb> query carries ({} without payload)."""
    if query.payload is None or not len(query.payload.to_bytes()):
        return {}
    args = msgpack.unpackb(query.payload.to_bytes(), raw=False)
    if not isinstance(args, dict):
        raise ValueError("command arguments must be a msgpack map")
    return args


def reply(query: zenoh.Query, data: dict) -> None:
    """Answer a cmd/<verb> query with a msgpack map."""
    query.reply(query.key_expr, msgpack.packb(data, use_bin_type=True))


def serve(service, session: zenoh.Session, banner: str) -> int:
    """Run a service until SIGTERM/SIGINT (which set ``service.shutdown``), then clean up."""
    def stop(signum, frame):
        service.shutdown = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(banner, file=sys.stderr, flush=True)
    try:
        service.run()
    finally:
        service.token.undeclare()
        session.close()
    return 0


def publisher(session: zenoh.Session, robot: str, name: str, blocking: bool = False):
    """A publisher on ``vicmpc/<robot>/<name>``.

    Congestion control is DROP (a 1 kHz loop must never block on I/O; with BLOCK a stalled
    subscriber stalls put(), docs/design-facts.md) unless ``blocking`` — for the simulated clock,
    where nothing may be lost and nothing is real time.
    """
    congestion = zenoh.CongestionControl.BLOCK if blocking else zenoh.CongestionControl.DROP
    return session.declare_publisher(P.key(robot, name), congestion_control=congestion)
