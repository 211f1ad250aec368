"""The supervisor's short-lived zenoh session to the running system (:class:`Link`)."""

from __future__ import annotations

import argparse
import os
import time

import msgpack
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError

from ..transport import open_session, publisher, wait_for_peers


class Link:
    """A short-lived supervisor session: one sender id, its seq, helpers."""

    def __init__(self, args: argparse.Namespace, require_peers: bool = True):
        self.robot = args.robot
        self.session = open_session(args)
        self.sender = f"cli-{os.getpid()}-{time.time_ns() % 10**9}"
        self.hint = "" if not args.secure or args.identity == "supervisor" else \
            f" (as {args.identity} you may only read: cmd/* takes the supervisor's credentials)"
        self.seq = 0
        if require_peers and not wait_for_peers(self.session, args.timeout):
            self.close()
            raise VicmpcError(
                "no vicmpc service reachable over zenoh: start them with 'vicmpc up' "
                "(or check --connect/--config)")

    def close(self) -> None:
        self.session.close()

    def query(self, verb: str, args: dict | None = None, timeout: float = 5.0) -> list[dict]:
        """Ask every queryable of cmd/<verb>; returns the decoded replies."""
        payload = msgpack.packb(args or {}, use_bin_type=True)
        replies = self.session.get(P.key(self.robot, f"cmd/{verb}"), payload=payload,
                                   timeout=timeout, target=zenoh.QueryTarget.ALL,
                                   consolidation=zenoh.ConsolidationMode.NONE)
        out = []
        for reply in replies:
            if reply.ok is not None:
                out.append(msgpack.unpackb(reply.ok.payload.to_bytes(), raw=False))
        return out

    def loop_reply(self, verb: str, args: dict | None = None) -> dict:
        for reply in self.query(verb, args):
            if "clock" in reply and reply.get("service") != "mpc":
                if not reply.get("ok"):
                    raise VicmpcError(f"the loop refused {verb}: {reply.get('message')}")
                return reply
        raise VicmpcError(f"the loop did not answer cmd/{verb}: is vicmpc-loop running?"
                          f"{self.hint}")

    def put(self, kind: str, t: float, **fields) -> None:
        """Publish one message and make sure it leaves before the session closes."""
        self.seq += 1
        pub = publisher(self.session, self.robot, kind, blocking=True)  # the CLI may wait
        deadline = time.monotonic() + 2.0
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        pub.put(P.encode(kind, seq=self.seq, t=t, sender=self.sender, **fields))
        time.sleep(0.05)
        pub.undeclare()
