"""``vicmpc up`` and ``down``: the services' processes on this host, and their pid file."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from vicmpc.common.errors import VicmpcError
from vicmpc.common.inputs import output_dir, read_json

from ..security import credentials
from .fleet import SERVICES
from .link import Link
from .status import alive_services


def _run_path(args) -> Path:
    """``--run-dir``, by default runs/live/<robot>."""
    return Path(args.run_dir or f"runs/live/{args.robot}")


def _run_dir(args) -> Path:
    return output_dir(str(_run_path(args)), "--run-dir")


def _read_pids(path: Path) -> dict[str, int]:
    """``pids.json`` as 'vicmpc up' wrote it ({service: pid}); VicmpcError if it is not."""
    pids = read_json(str(path), "pid file")
    if not (isinstance(pids, dict) and all(type(p) is int and p > 1 for p in pids.values())):
        raise VicmpcError(f"{path} is not what 'vicmpc up' writes ({{service: pid}}); stop the "
                          "services by hand and remove it")
    return pids


def parse_services(value: str) -> tuple[str, ...]:
    """The ``--services`` list: a comma-separated subset of loop, mpc, supervisor."""
    names = tuple(dict.fromkeys(n.strip() for n in value.split(",") if n.strip()))
    unknown = [n for n in names if n not in SERVICES]
    if unknown or not names:
        raise argparse.ArgumentTypeError(
            f"give a comma-separated subset of {','.join(SERVICES)} (not {value!r})")
    return names


def _zenoh_flags(args) -> list[str]:
    """The zenoh flags of ``up``, given alike to every service it starts."""
    flags = ["--robot", args.robot]
    if args.config:
        flags += ["--config", args.config]
    if args.mode:
        flags += ["--mode", args.mode]
    for endpoint in args.connect:
        flags += ["--connect", endpoint]
    for endpoint in args.listen:
        flags += ["--listen", endpoint]
    return flags


def _service_commands(args: argparse.Namespace) -> dict[str, list[str]]:
    py = sys.executable
    common = ["--clock", args.clock, *_zenoh_flags(args)]  # the MPC asks the loop the rest
    if args.cpus is not None:
        common += ["--cpus", args.cpus]
    loop_only = ["--friction", args.friction] if args.friction else []
    if args.rt_priority is not None:
        loop_only += ["--rt-priority", str(args.rt_priority)]
    if args.spin is not None:
        loop_only += ["--spin", str(args.spin)]
    if args.warm_caches is not None:
        loop_only += ["--warm-caches", args.warm_caches]
    if args.cpu_latency is not None:
        loop_only += ["--cpu-latency", str(args.cpu_latency)]
    return {
        "loop": [py, "-m", "vicmpc.services.loop.main", "--scenario", args.scenario, *common,
                 "--strategy", args.strategy, *loop_only, *_plant_flags(args)],
        "mpc": [py, "-m", "vicmpc.services.mpc.main", *common, "--solver", args.solver],
        "supervisor": [py, "-m", "vicmpc.services.supervisor.cli", "watch", *_zenoh_flags(args)],
    }


def _running(pids_file: Path) -> dict[str, int]:
    """The services of a pid file that are still running."""
    if not pids_file.exists():
        return {}
    return {name: pid for name, pid in _read_pids(pids_file).items() if _alive(pid)}


def _spawn(commands: dict[str, list[str]], run_dir: Path) -> dict[str, int]:
    pids = {}
    for name, command in commands.items():
        log = open(run_dir / f"{name}.log", "ab")  # noqa: SIM115 (the child owns it)
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL, start_new_session=True)
        pids[name] = process.pid
        if name == "loop":
            time.sleep(0.5)  # let the loop listen before the others connect
    return pids


def _wait_alive(args: argparse.Namespace, wanted: set[str]) -> set[str]:
    """The services of ``wanted`` whose tokens appeared within ``args.timeout`` seconds."""
    link = Link(args, require_peers=False)
    try:
        deadline = time.monotonic() + args.timeout
        seen: set[str] = set()
        while time.monotonic() < deadline and not wanted <= seen:
            seen = alive_services(link)
            time.sleep(0.2)
    finally:
        link.close()
    return seen & wanted


def cmd_up(args: argparse.Namespace) -> int:
    run_dir = _run_dir(args)
    pids_file = run_dir / "pids.json"
    running = _running(pids_file)
    wanted = set(args.services)
    if wanted & set(running):
        raise VicmpcError(f"{sorted(wanted & set(running))} already running from {run_dir} "
                          f"(pids {running}); 'vicmpc down' first")
    commands = _service_commands(args)
    pids = _spawn({name: commands[name] + _secure_flags(args, name)  # this host's credentials
                   for name in SERVICES if name in wanted}, run_dir)
    pids_file.write_text(json.dumps({**running, **pids}))
    seen = _wait_alive(args, wanted)
    print(json.dumps({"pids": pids, "logs": str(run_dir), "alive": sorted(seen)}))
    if wanted - seen:
        print(f"vicmpc: {sorted(wanted - seen)} did not come up within {args.timeout} s; "
              f"stopping {sorted(pids)}. See {run_dir}/*.log", file=sys.stderr)
        _stop(pids)
        pids_file.write_text(json.dumps(running))
        return 1
    return 0


def _secure_flags(args: argparse.Namespace, service: str) -> list[str]:
    """``--secure DIR`` for a service (which uses its own identity), checked before spawning."""
    if not args.secure:
        return []
    credentials(Path(args.secure), service)  # raises, naming the missing file
    return ["--secure", str(Path(args.secure).resolve())]


def _plant_flags(args: argparse.Namespace) -> list[str]:
    """The loop's plant flags of ``vicmpc up`` (none for the emulator)."""
    if getattr(args, "plant", "mujoco") == "mujoco":
        return []
    return ["--plant", args.plant, "--robot-ip", args.robot_ip,
            "--realtime-config", args.realtime_config]


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie does not: a killed service's, until its new
    parent reaps it, must not keep ``up`` from starting it again)."""
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True  # no /proc: what kill(pid, 0) said


def _stop(pids: dict[str, int]) -> None:
    """SIGTERM, then SIGKILL after 10 s."""
    for pid in pids.values():
        if _alive(pid):
            os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and any(_alive(p) for p in pids.values()):
        time.sleep(0.1)
    for pid in pids.values():
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def cmd_down(args: argparse.Namespace) -> int:
    pids_file = _run_path(args) / "pids.json"
    if not pids_file.exists():
        print("vicmpc: nothing to stop (no pids.json)", file=sys.stderr)
        return 0
    pids = _read_pids(pids_file)
    _stop(pids)
    pids_file.unlink()
    print(json.dumps({"stopped": pids}))
    return 0
