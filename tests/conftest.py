import json
import os
import random
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from vicmpc.common.robot import load_robot


@pytest.fixture(scope="session")
def fr3():
    return load_robot("fr3")


@pytest.fixture(scope="session")
def mass1d():
    return load_robot("mass1d")


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)


REPO = Path(__file__).resolve().parents[1]


def _franka_sim_unavailable() -> str | None:
    """Why the Franka protocol simulator cannot run here (None when it can)."""
    try:
        import pylibfranka  # noqa: F401
    except ImportError:
        return (f"pylibfranka is not installed for Python {sys.version_info.major}."
                f"{sys.version_info.minor} (vicmpc[franka] has wheels for 3.10-3.12, x86-64)")
    if not (REPO / ".venv-franka-sim" / "bin" / "python").exists():
        return "no .venv-franka-sim: run deploy/franka-sim-setup.sh (deploy/test.sh does)"
    return None


class FrankaSim:
    """A running franka-sim server: its address, and pushes on its arm."""

    def __init__(self, host: str, process: subprocess.Popen):
        self.host, self._process = host, process

    def push(self, force) -> None:
        """Apply ``force`` [N] (3,), world frame, to link 7 from now on (zero ends it)."""
        self._process.stdin.write("push {} {} {}\n".format(*(float(f) for f in force)))
        self._process.stdin.flush()


@pytest.fixture(scope="module")
def franka_sim(tmp_path_factory):
    """A franka-sim server with its reflexes on, on a loopback address of its own.

    Spawned with the simulator's venv (deploy/franka_sim_server.py), at SCHED_FIFO where
    permitted (the machines are shared); yields a :class:`FrankaSim`. libfranka's port is
    fixed (1337), so each server gets a random 127.x.y.z instead.
    """
    reason = _franka_sim_unavailable()
    if reason:
        pytest.skip(reason)
    host = "127.{}.{}.{}".format(*random.Random().sample(range(2, 254), 3))
    log = tmp_path_factory.mktemp("franka-sim") / "server.log"
    with log.open("w") as err:
        server = subprocess.Popen(
            [str(REPO / ".venv-franka-sim" / "bin" / "python"),
             str(REPO / "deploy" / "franka_sim_server.py"), "--host", host,
             "--rt-priority", "90"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True,
            preexec_fn=_off_the_loops_cpu,
        )
    try:
        line = _first_line(server, timeout=60.0)
        if line != f"listening {host}":
            raise AssertionError(f"franka-sim did not start: {line!r}\n{log.read_text()}")
        yield FrankaSim(host, server)
    finally:
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()


def realtime_neighbours() -> list[str]:
    """Other users' realtime processes on this machine (SCHED_FIFO or SCHED_RR, not kernel
    threads, not started from this repository): on a shared machine they take the CPU time
    a robot's loop needs, and a failure message should say so."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if os.sched_getscheduler(int(entry.name)) not in (os.SCHED_FIFO, os.SCHED_RR):
                continue
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
            cwd = os.readlink(entry / "cwd")
        except OSError:  # ended meanwhile, or not ours to look at
            continue
        if command and not cwd.startswith(str(REPO)):
            found.append(f"{entry.name} ({cwd}): {command[:100]}")
    return found


def _off_the_loops_cpu() -> None:
    """Keep the simulator (SCHED_FIFO, about half a CPU) off the last CPU, where the loop
    pins itself (``--cpus auto``): it would otherwise preempt the loop inside its 1 ms."""
    cpus = os.sched_getaffinity(0)
    if len(cpus) > 1:
        os.sched_setaffinity(0, cpus - {max(cpus)})


def _first_line(process: subprocess.Popen, timeout: float) -> str:
    """The first stdout line of ``process`` ('' if it exits or ``timeout`` [s] passes first)."""
    ready, _, _ = select.select([process.stdout], [], [], timeout)
    return process.stdout.readline().strip() if ready else ""


class NonFiniteStrategy:
    """A strategy gone wrong: NaN gains, so a non-finite torque (for the guards' tests)."""

    name = "broken"

    def gains(self, t, modes, K_ref):
        from vicmpc.common.strategies import Gains

        nan = np.full_like(K_ref, np.nan)
        return Gains(nan, nan, modes.v, modes.v, "reference")


def free_port() -> int:
    """A free TCP port on loopback (for a system of its own per test)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class System:
    """The three services brought up by ``vicmpc up`` on a loopback port of their own, and the
    CLI and a zenoh session to drive them (shared by the integration tests)."""

    def __init__(self, tmp_path, clock):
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
                     "--listen", self.endpoint, *self.zenoh_flags())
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



class ClosedLoop:
    """A LoopCore of a scenario on a fresh emulator, run tick by tick without an optimiser
    (the simulator's loop), so a test can look at, or switch, the core between ticks."""

    def __init__(self, core, scenario):
        from vicmpc.common.plant import MujocoPlant

        self.core, self.scenario = core, scenario
        self.plant = MujocoPlant(scenario.robot, scenario.q0, scenario.qd0,
                                 friction=scenario.friction)
        self.state = self.plant.state()

    def run(self, duration: float, on_tick=None) -> None:
        """``duration`` [s] of ticks; ``on_tick(core, tick)`` after each tick's torque."""
        for _ in range(int(round(duration / self.scenario.robot.dt))):
            self.core.prepare(self.state)
            tick = self.core.act(self.state)
            if on_tick is not None:
                on_tick(self.core, tick)
            wrench = self.scenario.wrench_at(self.state.t)
            if (wrench != self.plant.applied_wrench).any():
                self.plant.set_wrench(wrench)
            self.state = self.plant.step(tick.tau)


@pytest.fixture
def peer_sessions():
    """Two zenoh peer sessions of this process linked on a free loopback port: (the
    listener, the one that connects to it)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sessions = []
    for kind in ("listen", "connect"):
        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5(f"{kind}/endpoints", json.dumps([endpoint]))
        sessions.append(zenoh.open(config))
    deadline = time.monotonic() + 10.0
    while not list(sessions[1].info.peers_zid()) and time.monotonic() < deadline:
        time.sleep(0.02)
    try:
        yield tuple(sessions)
    finally:
        for session in sessions:
            session.close()
