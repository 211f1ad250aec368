"""Commands that send to the loop: ``kref set|load``, ``force apply`` (each confirmed by the
loop's counts) and ``recover``."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from vicmpc.common.errors import VicmpcError
from vicmpc.common.inputs import parse_json, read_json
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedule_validation import validate
from vicmpc.common.schedules import from_dict, to_dict

from .link import Link

#: Seconds ``kref set`` and ``force apply`` wait for the loop to count what they sent.
CONFIRM_S = 2.0


def _start_time(config: dict, args) -> float:
    return float(args.at) if args.at is not None else float(config["t"]) + float(args.in_)


def _send_confirmed(link: Link, kind: str, config: dict, start: float,
                    **fields) -> dict | None:
    """Put one ``kref`` or ``wrench`` and return the loop's configuration once it has counted
    it: a message the loop refused (or never received) is an error naming the reason, not a
    silent loss. None where the loop is not ticking (stopped, or on the sim clock between
    steps): it reads the message at its next tick."""
    accepted, rejected = int(config[f"{kind}_accepted"]), dict(config[f"{kind}_rejected"])
    link.put(kind, t=start, start=start, **fields)
    if config["clock"] == "sim" or not config["running"]:
        return None  # read at the loop's next tick, which whoever drives the clock makes
    deadline = time.monotonic() + CONFIRM_S
    while True:
        config = link.loop_reply("config")
        now_accepted = int(config[f"{kind}_accepted"])
        if now_accepted > accepted:
            return config
        if now_accepted < accepted:  # counts start again at a reset, which drops the schedules
            raise VicmpcError(f"the loop was reset while the {kind} was on its way (a reset "
                              "starts from the scenario's schedules): send it again")
        refused = sorted(reason for reason, n in config[f"{kind}_rejected"].items()
                         if n > rejected.get(reason, 0))
        if refused:
            raise VicmpcError(f"the loop refused the {kind}: {', '.join(refused)} (its "
                              "rejection counts; 'vicmpc status' shows them all)")
        if time.monotonic() > deadline:
            raise VicmpcError(f"the loop did not take the {kind} within {CONFIRM_S:g} s: "
                              "is another supervisor sending, or the network dropping it?")
        time.sleep(0.05)


def _schedule_from_args(args, m: int):
    if getattr(args, "file", None):
        data = read_json(args.file, "schedule")
    elif args.diag is not None:
        data = {"kind": "constant", "K": args.diag}
    elif args.matrix is not None:
        data = {"kind": "constant", "K": parse_json(args.matrix, "--matrix")}
    elif args.schedule is not None:
        data = parse_json(args.schedule, "--schedule")
    else:
        raise VicmpcError("give --diag, --matrix or --schedule")
    schedule = from_dict(data, m=m)
    validate(schedule, 0.0, args.check_span)
    return schedule


def cmd_kref(args: argparse.Namespace) -> int:
    m = make_scenario(args.scenario).task.m
    schedule = _schedule_from_args(args, m)  # refuses invalid input before any I/O
    link = Link(args)
    try:
        config = link.loop_reply("config")
        start = _start_time(config, args)
        taken = _send_confirmed(link, "kref", config, start, schedule=to_dict(schedule))
    finally:
        link.close()
    confirmed = {} if taken is None else {"kref_version": taken["kref_version"],
                                          "kref_ids": taken["kref_ids"]}
    print(json.dumps({"sent": "kref", "start": start, "schedule": to_dict(schedule),
                      "taken": taken is not None, **confirmed}))
    return 0


def check_wrench(values: list[float], duration: float) -> np.ndarray:
    """Refuse a wrench the emulator would reject, with the reason."""
    wrench = np.asarray(values, dtype=float)
    if wrench.shape != (6,):
        raise VicmpcError(f"--wrench takes 6 numbers fx fy fz tx ty tz, got {len(values)}")
    if not np.all(np.isfinite(wrench)):
        raise VicmpcError("--wrench has non-finite entries")
    if np.linalg.norm(wrench[:3]) > 200.0 or np.linalg.norm(wrench[3:]) > 30.0:
        raise VicmpcError("--wrench is above the emulator's limits (200 N, 30 Nm)")
    if not (np.isfinite(duration) and 0.0 < duration <= 3600.0):
        raise VicmpcError("--duration must be in (0, 3600] seconds")
    return wrench


def cmd_force(args: argparse.Namespace) -> int:
    wrench = check_wrench(args.wrench, args.duration)
    link = Link(args)
    try:
        config = link.loop_reply("config")
        start = _start_time(config, args)
        taken = _send_confirmed(link, "wrench", config, start, wrench=wrench, frame="world",
                                duration=float(args.duration))
    finally:
        link.close()
    print(json.dumps({"sent": "wrench", "start": start, "duration": args.duration,
                      "wrench": wrench.tolist(), "taken": taken is not None}))
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    """Ask the loop to clear its fault (on a robot: libfranka's error recovery) and run."""
    link = Link(args)
    try:
        answer = link.loop_reply("recover")
    finally:
        link.close()
    print(json.dumps({k: answer.get(k) for k in ("message", "recovered", "recovery_s",
                                                  "running", "t", "plant", "safety")}))
    return 0
