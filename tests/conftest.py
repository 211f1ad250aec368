import bisect
import contextlib
import json
import os
import random
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.ocp import OcpBounds, OcpProblem
from vicmpc.common.robot import load_robot
from vicmpc.common.scenarios import Scenario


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


def fr3_like_problem(rng, N=26, F=None):
    """Λ with an FR3-like spread (a light tool axis) and scenario B's K_ref."""
    A = np.eye(6) + 0.2 * rng.normal(size=(6, 6))
    Lambda = A @ np.diag([4.0, 3.0, 2.5, 0.05, 0.04, 0.0035]) @ A.T
    t = np.arange(N + 1) / N
    K_ref = np.array([np.diag([100 + 75 * np.sin(2 * s), 200, 200, 50, 50, 50]) for s in t])
    return OcpProblem(
        Lambda=Lambda,
        z0=np.r_[0.01 * rng.normal(size=6), 0.1 * rng.normal(size=6)],
        F_ext=np.zeros(6) if F is None else F,
        K_ref=K_ref, T=1.0, w=[0.01, 0.1, 0.1, 1, 1, 1], eta=1400.0,
        xi_ref=np.sqrt(0.5), eps=1e-3 * np.ones(12),
    )


def scenario_a_problem():
    N, T = 100, 10.0
    t = np.arange(N + 1) * T / N
    return OcpProblem(
        Lambda=[[10.0]], z0=[4.0, 8.0], F_ext=[0.0], K_ref=(12 + 10 * np.sin(t)).reshape(-1, 1, 1),
        T=T, w=[1.0], eta=20.0, xi_ref=0.5 / np.sqrt(120.0), eps=[1e-3, 1e-3],
    )


def infeasible_box_problem(rng):
    """Gains pinned near the references cannot bring a large error into the box in 50 ms."""
    problem = fr3_like_problem(rng)
    pinned = OcpBounds(v_min_ratio=0.99, v_max_ratio=1.01, xi_min=0.70, xi_max=0.71)
    return OcpProblem(**{**problem.__dict__, "T": 0.05, "bounds": pinned,
                         "z0": np.r_[0.2 * np.ones(6), np.zeros(6)]})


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


def wait_reachable(session, key: str, timeout: float = 5.0) -> None:
    """Wait until a query on ``key`` from ``session`` is answered: a queryable declared by
    another session reaches this one only after a while."""
    deadline = time.monotonic() + timeout
    while not any(r.ok is not None for r in session.get(key, timeout=0.2)):
        assert time.monotonic() < deadline, f"nothing answered {key} within {timeout} s"
        time.sleep(0.02)


def wait_matching(publisher, timeout: float = 5.0) -> None:
    """Wait until ``publisher`` has a subscriber: a put before another session's subscriber
    is known reaches no one."""
    deadline = time.monotonic() + timeout
    while not publisher.matching_status.matching:
        assert time.monotonic() < deadline, f"no subscriber of {publisher.key_expr} within " \
                                            f"{timeout} s"
        time.sleep(0.02)


# -- the attack tests' read-back of what the loop applied ------------------------------------


class PayloadSample:
    """A zenoh sample as a subscriber's callback reads it (``sample.payload.to_bytes()``),
    for handing a payload to a callback the way zenoh's thread does."""

    def __init__(self, payload: bytes):
        self.payload = self
        self._bytes = payload

    def to_bytes(self) -> bytes:
        return self._bytes


class StateWatch:
    """The loop's state samples as heard on zenoh: the read-back of what it applied.

    Keeps, per sample of a ``loop-*`` sender (each sender's sequence increasing: replays and
    the fuzzer's forgeries, marked ``gain_source: fuzz``, are skipped), the wall time, seq, loop
    time, watchdog, gain source, fault and sender, the raw bytes of :data:`ARRAYS`, and the
    newest sample whole (:meth:`now`, what a forger copies).
    """

    ARRAYS = ("K_d", "D_d", "v", "xi", "v_ref", "K_ref", "tau")

    def __init__(self, session: zenoh.Session, robot: str = "fr3"):
        self._lock = threading.Lock()
        self.rows: list[tuple] = []
        self._raw: dict[str, list[bytes]] = {name: [] for name in self.ARRAYS}
        self._last_seq: dict[str, int] = {}
        self.latest: dict | None = None
        self.sub = session.declare_subscriber(P.key(robot, "state"), self._on_state)

    def _on_state(self, sample) -> None:
        try:
            body = P.unpack(sample.payload.to_bytes())
        except P.ProtocolError:
            return
        sender, seq = body.get("sender"), body.get("seq")
        if (body.get("gain_source") == "fuzz" or not isinstance(sender, str)
                or not sender.startswith("loop-") or type(seq) is not int
                or seq <= self._last_seq.get(sender, -1)):
            return
        self._last_seq[sender] = seq
        with self._lock:
            self.rows.append((time.monotonic(), seq, body["t"], body["watchdog"],
                              body["gain_source"], body["fault"], sender))
            for name in self.ARRAYS:
                self._raw[name].append(body[name])
            self.latest = body

    def now(self) -> tuple[float, dict]:
        """The loop's newest time [s] as heard, and its newest sample (raw body)."""
        latest = self.latest
        if latest is None:
            raise AssertionError("no state sample from the loop heard yet")
        return latest["t"], latest

    def wait(self, predicate, timeout: float, what: str, since: float | None = None) -> tuple:
        """The first row heard from wall time ``since`` on (default: from now on) for which
        ``predicate(row)`` holds (rows are (wall, seq, t, watchdog, gain_source, fault,
        sender))."""
        with self._lock:
            start = len(self.rows) if since is None else \
                bisect.bisect_right(self.rows, since, key=lambda row: row[0])
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                rows = self.rows[start:]
            for row in rows:
                if predicate(row):
                    return row
            start += len(rows)
            time.sleep(0.02)
        last = self.rows[-1] if self.rows else None
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; last row {last}")

    def close(self) -> None:
        self.sub.undeclare()

    def arrays(self, m: int, n: int, since: float = -np.inf) -> dict[str, np.ndarray]:
        """Everything heard (from wall time ``since`` on) as arrays: ``wall``, ``seq``, ``t``,
        ``watchdog``, ``source``, ``fault``, ``sender`` and :data:`ARRAYS` reshaped."""
        shapes = {"K_d": (m, m), "D_d": (m, m), "K_ref": (m, m), "v": (m,), "xi": (m,),
                  "v_ref": (m,), "tau": (n,)}
        with self._lock:
            rows = list(self.rows)
            raw = {name: list(values) for name, values in self._raw.items()}
        keep = [i for i, row in enumerate(rows) if row[0] >= since]
        out: dict[str, np.ndarray] = {
            name: np.array([rows[i][k] for i in keep])
            for k, name in enumerate(("wall", "seq", "t", "watchdog", "source", "fault",
                                      "sender"))}
        for name, shape in shapes.items():
            data = b"".join(raw[name][i] for i in keep)
            out[name] = np.frombuffer(data, dtype="<f8").reshape(-1, *shape)
        return out


def limit_violations(a: dict[str, np.ndarray], scenario: Scenario) -> dict[str, int]:
    """Samples of :meth:`StateWatch.arrays` where what the loop applied left its bounds.

    - ``v``: a plan's v above the OCP's absolute v_max, or outside [v_min, v_max]·v_ref
      (allowing the drift of v_ref(t) within a plan, at most :data:`V_REF_DRIFT`) where the
      loop's K_ref did not jump within the horizon T before (a plan solved before a schedule
      took over is for the K_ref it was solved for; ``v_after_jump`` counts those samples);
      ``xi``: ξ outside [ξ_min, ξ_max];
    - ``K_d``, ``D_d``: not positive semi-definite, or not ≼ diag(K_max) (diag(D_max)), the
      loop's absolute bounds per task axis (eigenvalues of S K_d S, S = diag(K_max)^(−1/2));
    - ``tau``: |τ| above τ_max, ``tau_rate``: a step between consecutive samples of one loop
      above τ̇_max·Δt per tick.
    """
    b, robot = scenario.mpc.bounds, scenario.robot
    plan = a["source"] == "plan"
    steady = plan & ~_after_jump(a, scenario.mpc.T)
    v, ratio = a["v"][plan], a["v"][steady] / a["v_ref"][steady]
    xi = a["xi"][~np.isnan(a["xi"]).any(axis=1)]
    K_max, D_max = absolute_gain_bounds(scenario)
    tau = np.abs(a["tau"]) > robot.tau_max * (1 + 1e-9)
    same = (np.diff(a["seq"]) > 0) & (a["sender"][1:] == a["sender"][:-1])
    step = np.abs(np.diff(a["tau"], axis=0))[same]
    allowed = (robot.tau_rate_max * robot.dt * np.diff(a["seq"])[same])[:, None]
    return {
        "v": int((v > b.v_max * (1 + 1e-6)).any(axis=1).sum()
                 + ((ratio < b.v_min_ratio / V_REF_DRIFT)
                    | (ratio > b.v_max_ratio * V_REF_DRIFT)).any(axis=1).sum()),
        "v_after_jump": int((plan & ~steady).sum()),
        "xi": int(((xi < b.xi_min - 1e-6) | (xi > b.xi_max + 1e-6)).any(axis=1).sum()),
        "K_d": _outside(a["K_d"], K_max),
        "D_d": _outside(a["D_d"], D_max),
        "tau": int(tau.any(axis=1).sum()),
        "tau_rate": int((step > allowed * (1 + 1e-6) + 1e-9).any(axis=1).sum()),
    }


def _after_jump(a: dict[str, np.ndarray], T: float) -> np.ndarray:
    """Samples within T [s] after the loop's K_ref jumped (a diagonal entry changed by more
    than :data:`V_REF_DRIFT` from one sample to the next: a schedule taking over)."""
    diag = np.log(np.abs(np.diagonal(a["K_ref"], axis1=1, axis2=2)) + 1e-300)
    jumped = np.zeros(len(diag), dtype=bool)
    jumped[1:] = (np.abs(np.diff(diag, axis=0)) > np.log(V_REF_DRIFT)).any(axis=1)
    jumped[1:] |= a["sender"][1:] != a["sender"][:-1]  # a restarted loop
    last = np.maximum.accumulate(np.where(jumped, np.arange(len(diag)), -1))
    since = np.where(last >= 0, a["t"] - a["t"][np.maximum(last, 0)], np.inf)
    return since <= T


def _outside(A: np.ndarray, bound: np.ndarray) -> int:
    """How many of the matrices A (k, m, m) are not within 0 ≼ A ≼ diag(bound)."""
    if not len(A):
        return 0
    s = 1.0 / np.sqrt(bound)
    eig = np.linalg.eigvalsh(A * s[:, None] * s[None, :])
    return int(((eig < -1e-9) | (eig > 1.0 + 1e-9)).any(axis=1).sum())


#: How far v_ref(t) may drift from the instant a plan was checked to a tick that follows it
#: (Λ(q) and K_ref(t) change within a plan's span; scenario C: about 10 %).
V_REF_DRIFT = 1.25


def absolute_gain_bounds(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """K_max and D_max per task axis (m,): the loop's absolute bounds (its safety settings)."""
    safety = getattr(scenario, "safety", None)
    if safety is None:
        raise AssertionError("the loop's absolute gain bounds (Scenario.safety) are not on this "
                             "branch yet: issue 10, the loop's last line")
    task = scenario.task
    rotations, translations = (3 if task.orientation else 0), len(task.translation_axes)
    K = [safety.k_max_translation] * translations + [safety.k_max_rotation] * rotations
    D = [safety.d_max_translation] * translations + [safety.d_max_rotation] * rotations
    return np.array(K), np.array(D)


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


# -- two hosts: network namespaces --------------------------------------------------------------

#: Addresses that exist only inside the two namespaces :class:`TwoHosts` creates.
HUB_ADDRESS, CELL_ADDRESS = "10.213.0.1", "10.213.0.2"


class TwoHosts:
    """Network namespaces ``hub`` (10.213.0.1/24) and ``cell`` (10.213.0.2/24) joined by a veth
    pair; nothing outside them is ever addressed."""

    def __init__(self):
        tag = os.getpid()
        self.hub, self.cell = f"vicmpc-hub-{tag}", f"vicmpc-cell-{tag}"
        self.hub_link, self.cell_link = f"vh{tag}"[:15], f"vc{tag}"[:15]
        self.created: list[str] = []

    def _ip(self, *args: str) -> None:
        done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
        if done.returncode != 0:
            raise OSError(f"ip {' '.join(args)}: {done.stderr.strip()}")

    def create(self) -> None:
        for name in (self.hub, self.cell):
            self._ip("netns", "add", name)
            self.created.append(name)
        self._ip("link", "add", self.hub_link, "netns", self.hub, "type", "veth",
                 "peer", "name", self.cell_link, "netns", self.cell)
        for ns, link, address in ((self.hub, self.hub_link, HUB_ADDRESS),
                                  (self.cell, self.cell_link, CELL_ADDRESS)):
            self._ip("-n", ns, "addr", "add", f"{address}/24", "dev", link)
            self._ip("-n", ns, "link", "set", "lo", "up")
            self._ip("-n", ns, "link", "set", link, "up")

    def set_link(self, up: bool) -> None:
        self._ip("-n", self.cell, "link", "set", self.cell_link, "up" if up else "down")

    def delete(self) -> None:
        for name in self.created:
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=30)
        self.created.clear()

    def prefix(self, ns: str) -> list[str]:
        return ["ip", "netns", "exec", ns]


@pytest.fixture
def two_hosts():
    if not sys.platform.startswith("linux") or shutil.which("ip") is None:
        pytest.skip("two hosts need Linux network namespaces and iproute2's 'ip'")
    if os.geteuid() != 0:
        pytest.skip("two hosts need root to create network namespaces (ip netns add)")
    hosts = TwoHosts()
    try:
        hosts.create()
    except OSError as exc:
        hosts.delete()
        pytest.skip(f"network namespaces are not permitted here: {exc}")
    try:
        yield hosts
    finally:
        hosts.delete()




def with_plant_step(scenario: Scenario, divisor: int, directory: Path) -> Scenario:
    """``scenario`` with its plant's (and so its loop's) period divided by ``divisor``: the
    robot reloaded from a copy of its MJCF file in ``directory`` whose MuJoCo timestep is
    Δt / divisor (same file name, so the model keeps its name and limits)."""
    import dataclasses
    import re

    source = scenario.robot.path.read_text()
    step = scenario.robot.dt / divisor
    text, count = re.subn(r'timestep="[^"]*"', f'timestep="{step!r}"', source, count=1)
    assert count == 1, f"{scenario.robot.path} sets no timestep"
    folder = directory / f"step-{divisor}"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / scenario.robot.path.name
    path.write_text(text)
    robot = load_robot(str(path))
    assert robot.dt == step
    return dataclasses.replace(scenario, robot=robot)


def state_payload(seq: int, m: int = 6, n: int = 7, rng: np.random.Generator | None = None,
                  **fields) -> bytes:
    """A ``state`` sample as the loop sends one (random values of the right kinds; ``fields``
    override or, given None, drop the passivity terms or the optional arrays)."""
    rng = rng or np.random.default_rng(seq)
    a = rng.normal(size=(m, m))
    body = dict(m=m, n=n, q=rng.normal(size=n), qd=rng.normal(size=n),
                x_err=rng.normal(size=m), xd_err=rng.normal(size=m),
                Lambda=a @ a.T + m * np.eye(m), F_ext_hat=rng.normal(size=m),
                K_d=np.diag(rng.uniform(100, 900, m)), D_d=np.diag(rng.uniform(10, 50, m)),
                K_ref=np.diag(rng.uniform(100, 900, m)), H=np.eye(m),
                v=rng.uniform(1, 2, m), xi=np.full(m, np.nan), v_ref=rng.uniform(1, 2, m),
                tau=rng.normal(size=n), ee_position=rng.normal(size=3), gain_source="plan",
                watchdog="plan", strategy="mpc", solve=False, kref_count=1, plant="mujoco",
                fault="", kref_version=1, safety="", F_ext=rng.normal(size=m),
                wrench=rng.normal(size=6), storage=float(rng.uniform()),
                dissipation_power=float(rng.uniform()), port_power=float(rng.normal()),
                stiffness_power=0.0, dissipated_energy=1.0, port_energy=0.5,
                stiffness_energy=0.1, stiffness_energy_injected=0.2, switch_energy=0.0)
    body.update(fields)
    body = {k: v for k, v in body.items() if v is not None}
    return P.encode("state", seq=seq, t=1e-3 * seq, sender="loop-1", **body)
