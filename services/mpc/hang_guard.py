"""The MPC's last resort against a solver that hangs inside native code."""

from __future__ import annotations

import os
import sys
import threading
import time


class HangGuard(threading.Thread):
    """Ends the process when one solve runs longer than ``limit`` seconds."""

    def __init__(self, limit: float):
        super().__init__(daemon=True)
        self.limit = limit
        self.started_at: float | None = None

    def run(self) -> None:
        while True:
            started = self.started_at
            if started is not None and time.monotonic() - started > self.limit:
                print(f"vicmpc-mpc: a solve ran longer than {self.limit} s; exiting so that "
                      "the service is restarted", file=sys.stderr, flush=True)
                os._exit(3)
            time.sleep(0.05)


