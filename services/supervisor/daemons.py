"""The supervisor's long-running processes: ``vicmpc watch`` (started by ``up``) and
``vicmpc router``."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time

import zenoh

from vicmpc.common import protocol as P

from ..transport import open_session, publisher
from .watch import StatusAges


def cmd_watch(args: argparse.Namespace) -> int:
    """The supervisor's long-running process: liveliness, health log, status/supervisor."""
    session = open_session(args)
    token = session.liveliness().declare_token(P.key(args.robot, "alive/supervisor"))
    status_pub = publisher(session, args.robot, "status/supervisor")
    sub = session.declare_subscriber(P.key(args.robot, "status/*"),
                                     zenoh.handlers.RingChannel(64))
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    seen = StatusAges(args.robot)
    seq = 0
    next_report = time.monotonic()
    sender = f"supervisor-{os.getpid()}"
    while not stop["now"]:
        sample = sub.try_recv()
        if sample is not None:
            seen.receive(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())
            continue
        now = time.monotonic()
        if now >= next_report:
            seq += 1
            health = seen.ages(now)
            status_pub.put(P.encode("status", seq=seq, t=0.0, sender=sender,
                                   service="supervisor", data={
                                       "last_status_age_s": health,
                                       "rejections": dict(seen.rejections)}))
            print(f"vicmpc watch: status ages {health}", flush=True)
            next_report = now + args.period
        time.sleep(0.01)
    token.undeclare()
    session.close()
    return 0


def cmd_router(args: argparse.Namespace) -> int:
    """A zenoh router: a zenoh-python session in router mode (there is no zenohd here)."""
    if args.mode is None:
        args.mode = "router"
    if not args.listen and not args.config:
        args.listen = ["tcp/0.0.0.0:7447"]
    session = open_session(args, listens_by_default=True)
    print(f"vicmpc router: zid {session.info.zid()}", file=sys.stderr, flush=True)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    while not stop["now"]:
        time.sleep(0.2)
    session.close()
    return 0
