"""The three services as ``vicmpc up`` brings them up on a loopback port of their own, and
waiting on processes and the files they write."""

import contextlib
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import zenoh


def free_port() -> int:
    """A free TCP port on loopback (for a system of its own per test)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class System:
    """The three services brought up by ``vicmpc up`` on a loopback port of their own, and the
    CLI and a zenoh session to drive them (shared by the integration tests)."""

    def __init__(self, tmp_path, clock, *up_flags):
        self.up_flags = up_flags  # more of ``vicmpc up``'s flags
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.run_dir = tmp_path / "live"
        self.clock = clock

    def cli(self, *args, timeout=300, check=True):
        command = [sys.executable, "-m", "vicmpc.services.supervisor.cli", *args]
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
        if check and done.returncode != 0:
            raise AssertionError(f"{args} failed: {done.stderr}\n{self.logs()}")
        return done

    def zenoh_flags(self):
        return ["--connect", self.endpoint]

    def up(self):
        try:
            self.cli("up", "--clock", self.clock, "--run-dir", str(self.run_dir),
                     "--listen", self.endpoint, *self.zenoh_flags(), *self.up_flags)
        except BaseException:
            self.down()
            raise

    def down(self):
        self.cli("down", "--run-dir", str(self.run_dir), check=False)

    def pids(self):
        return json.loads((self.run_dir / "pids.json").read_text())

    def status(self, wait=1.5):
        done = self.cli("status", "--json", "--wait", str(wait), *self.zenoh_flags())
        return json.loads(done.stdout)

    def logs(self):
        out = []
        for name in ("loop", "mpc", "supervisor"):
            path = self.run_dir / f"{name}.log"
            if path.exists():
                out.append(f"--- {name}.log\n" + path.read_text()[-3000:])
        return "\n".join(out)

    def session(self):
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("connect/endpoints", json.dumps([self.endpoint]))
        return zenoh.open(config)

    def wait_for(self, predicate, timeout, what):
        deadline = time.monotonic() + timeout
        status = None
        while time.monotonic() < deadline:
            status = self.status(wait=0.8)
            if predicate(status):
                return status
        raise AssertionError(f"timed out waiting for {what}; last status {status}\n"
                             f"{self.logs()}")


def ended(pid: int) -> bool:
    """Whether process ``pid`` has exited (gone, or a zombie nobody has reaped yet)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def wait_json(path: Path, predicate, timeout: float, what: str, logs=lambda: "") -> dict:
    """The JSON in ``path`` once ``predicate`` holds for it (another process rewrites it);
    AssertionError with the last one seen and ``logs()`` after ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    seen: dict = {}
    while time.monotonic() < deadline:
        with contextlib.suppress(FileNotFoundError, json.JSONDecodeError):
            seen = json.loads(path.read_text())
            if predicate(seen):
                return seen
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}; last seen {seen}\n{logs()}")
