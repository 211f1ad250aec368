"""The loop service in the test's own process: a real zenoh session that only listens, the
MuJoCo emulator, ticked or queried by the test."""

import contextlib
from collections.abc import Iterator

from vicmpc.services.loop.arguments import parser
from vicmpc.services.loop.main import LoopService
from vicmpc.services.transport import open_session


@contextlib.contextmanager
def in_process_loop(*flags: str, clock: str = "realtime", strategy: str = "naive",
                    scenario: str = "paper-fr3-contact") -> Iterator[LoopService]:
    """A running :class:`LoopService` (``flags``: more of vicmpc-loop's), closed after."""
    args = parser().parse_args(["--scenario", scenario, "--strategy", strategy, "--clock",
                                clock, "--listen", "tcp/127.0.0.1:0", *flags])
    args.friction, args.autostart = None, True
    loop = LoopService(args, open_session(args, listens_by_default=True))
    try:
        yield loop
    finally:
        loop.session.close()
