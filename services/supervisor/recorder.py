"""``vicmpc record``: state and gains samples over zenoh into a trace, written as a run."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError
from vicmpc.common.inputs import output_dir
from vicmpc.common.loopcore import SOURCES
from vicmpc.common.metrics import summarise
from vicmpc.common.safety import reflex_index
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.trace import TraceBuilder, check_trace

from .link import Link
from .tracefile import write_trace


class Recorder:
    """Collects state and gains samples into a trace (never back-pressures the loop)."""

    def __init__(self, link: Link):
        ring = zenoh.handlers.RingChannel
        self.state = link.session.declare_subscriber(P.key(link.robot, "state"), ring(1 << 20))
        self.gains = link.session.declare_subscriber(P.key(link.robot, "gains"), ring(1 << 16))
        self.trace = TraceBuilder()
        self.t = -np.inf
        self.last_seq: int | None = None
        self.missing = 0
        self.rejected = 0
        self.received = 0

    def _drain(self, subscriber, name: str):
        """Decoded messages that arrived on ``subscriber`` (a bad one is counted, skipped)."""
        while (sample := subscriber.try_recv()) is not None:
            self.received += 1
            try:
                msg = P.decode(name, sample.payload.to_bytes())
            except P.ProtocolError:
                self.rejected += 1
                continue
            yield msg

    def poll(self) -> int:
        """Drain what arrived; returns the number of samples read."""
        before = self.received
        for msg in self._drain(self.state, "state"):
            if self.last_seq is not None and msg["seq"] > self.last_seq + 1:
                self.missing += msg["seq"] - self.last_seq - 1
            self.last_seq = msg["seq"]
            if msg["solve"] or msg["fault"]:  # a fault's sample repeats the last tick
                continue
            if msg["F_ext"] is None:
                msg["F_ext"] = np.zeros(msg["m"])
            if msg["wrench"] is None:
                msg["wrench"] = np.zeros(6)
            msg["gain_source"] = SOURCES.index(msg["gain_source"]) \
                if msg["gain_source"] in SOURCES else 0
            msg["safety"] = reflex_index(msg["safety"] or "")
            self.trace.add_tick(msg)
            self.t = msg["t"]
        for msg in self._drain(self.gains, "gains"):
            self.trace.add_solve(msg["t0"], msg["wall_s"], msg["found"], msg["cost"],
                                 msg["iterations"], msg["status"])
        return self.received - before


def write_run(trace: dict, info: dict, out: Path, plots: bool = True) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    check_trace(trace)
    write_trace(out / "trace.npz", trace)
    metrics = summarise(trace, info)
    metrics["info"] = info
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=json_default))
    if plots:
        from .plots import write_figures

        write_figures(trace, info, out)
    return metrics


def json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def run_info(scenario_name: str, strategy: str, clock: str, friction: bool | None,
          recorder: Recorder) -> dict:
    scenario = make_scenario(scenario_name, friction=friction)
    return {
        **scenario.run_info(), "strategy": strategy, "clock": clock, "terminated": None,
        "guard": None, "recorded_over_zenoh": True, "missing_samples": recorder.missing,
        "rejected_samples": recorder.rejected,
    }


def cmd_record(args: argparse.Namespace) -> int:
    if args.format == "mcap":
        from .export import require

        require()  # before recording, not after
    output_dir(args.out, "--out")
    link = Link(args)
    try:
        config = link.loop_reply("config")
        recorder = Recorder(link)
        deadline = time.monotonic() + args.duration
        while time.monotonic() < deadline:
            if recorder.poll() == 0:
                time.sleep(0.005)
        recorder.poll()
    finally:
        link.close()
    if len(recorder.trace) == 0:
        raise VicmpcError("no state samples arrived: is the loop running ('vicmpc status')?")
    info = run_info(config["scenario"], config["strategy"], config["clock"], config["friction"],
                 recorder)
    trace = recorder.trace.arrays()
    metrics = write_run(trace, info, Path(args.out), plots=not args.no_plots)
    summary = {"out": args.out, "ticks": len(recorder.trace), "missing": recorder.missing,
               "t_end": metrics["t_end"]}
    if args.format == "mcap":
        from .export import write_mcap

        summary["mcap"] = write_mcap(trace, info, Path(args.out) / "trace.mcap")["out"]
    print(json.dumps(summary))
    return 0
