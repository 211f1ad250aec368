"""Fixtures shared by the test modules; the helpers they share are in :mod:`tests.support`."""

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.kref import TimedSchedule
from vicmpc.common.robot import load_robot
from vicmpc.common.scenarios import make_scenario
from vicmpc.services.loop.settings_server import SettingsServer, Snapshot

from .support import REPO
from .support.franka_sim import FrankaSim, first_line, franka_sim_unavailable, off_the_loops_cpu
from .support.hosts import TwoHosts
from .support.system import free_port
from .support.zenoh_io import wait_reachable


@pytest.fixture(scope="session")
def fr3():
    return load_robot("fr3")


@pytest.fixture(scope="session")
def mass1d():
    return load_robot("mass1d")


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)


@pytest.fixture(scope="module")
def franka_sim(tmp_path_factory):
    """A franka-sim server with its reflexes on, on a loopback address of its own.

    Spawned with the simulator's venv (deploy/franka_sim_server.py), at SCHED_FIFO where
    permitted (the machines are shared); yields a :class:`FrankaSim`. libfranka's port is
    fixed (1337), so each server gets a random 127.x.y.z instead.
    """
    reason = franka_sim_unavailable()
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
            preexec_fn=off_the_loops_cpu,
        )
    try:
        line = first_line(server, timeout=60.0)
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


@pytest.fixture
def loop_settings(peer_sessions):
    """A loop's ``cmd/settings`` answered on the listener session as ``loop-1`` at version 0:
    call it with a scenario's name; it returns (the loop's session, the MPC's)."""
    loop, mpc = peer_sessions
    queryables = []

    def serve(scenario_name: str):
        scenario = make_scenario(scenario_name)
        store = TimedSchedule(scenario.schedule)
        server = SettingsServer("loop-1")
        server.offer(Snapshot(store.version, 0.0, scenario.name, scenario.task.m, scenario.mpc,
                              store.entries()))
        key = P.key("fr3", "cmd/settings")
        queryables.append(loop.declare_queryable(key, server))
        wait_reachable(mpc, key)
        return loop, mpc

    yield serve
    for queryable in queryables:
        queryable.undeclare()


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


@pytest.fixture
def realtime_sleeper():
    """A process of its own asleep at SCHED_FIFO 1 on every CPU this one may use (its pid);
    skips where SCHED_FIFO is not permitted."""
    code = ("import os, sys, time\n"
            "try:\n    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))\n"
            "except PermissionError:\n    print('refused', flush=True); sys.exit()\n"
            "print('ready', flush=True); time.sleep(120)\n")
    process = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        if process.stdout.readline().strip() != "ready":
            pytest.skip("SCHED_FIFO is not permitted here")
        yield process.pid
    finally:
        process.kill()
        process.wait(10)
