"""``vicmpc record``: state and gains samples over zenoh into a trace, written as a run."""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import time
from pathlib import Path

import numpy as np
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError
from vicmpc.common.inputs import output_dir
from vicmpc.common.loopcore import SOURCES
from vicmpc.common.messages import MESSAGES, WIRE_FLOAT
from vicmpc.common.metrics import summarise
from vicmpc.common.safety import reflex_index
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.trace import TICK_FIELDS, TraceBuilder, check_trace

from .link import Link
from .state_batch import StateBatch
from .tracefile import write_trace

#: Most state samples one :meth:`Recorder.poll` reads (checked as one batch).
BATCH = 8192


class Recorder:
    """Collects state and gains samples into a trace (never back-pressures the loop).

    State samples are validated in batches (:class:`.state_batch.StateBatch`): the recorder
    reads every tick's sample, and one by one the checks cost it more than the loop's tick.
    """

    def __init__(self, link: Link):
        ring = zenoh.handlers.RingChannel
        self.state = link.session.declare_subscriber(P.key(link.robot, "state"), ring(1 << 20))
        self.gains = link.session.declare_subscriber(P.key(link.robot, "gains"), ring(1 << 16))
        self.trace = RecordedTrace()
        self.batch = StateBatch()
        self.t = -np.inf
        self.last_seq: int | None = None
        self.missing = 0
        self.gains_rejected = 0
        self.received = 0
        self.requests = 0  #: valid solve requests seen (sim clock: one plan comes for each)

    @property
    def rejected(self) -> int:
        """Samples that did not decode (state and gains)."""
        return sum(self.batch.rejections.values()) + self.gains_rejected

    def poll(self) -> int:
        """Read what arrived (at most :data:`BATCH` state samples); returns how many."""
        before = self.received
        payloads = []
        while len(payloads) < BATCH and (sample := self.state.try_recv()) is not None:
            payloads.append(sample.payload.to_bytes())
        self.received += len(payloads)
        ticks = []
        for msg in self.batch.check(payloads):
            if self.last_seq is not None and msg["seq"] > self.last_seq + 1:
                self.missing += msg["seq"] - self.last_seq - 1
            self.last_seq = msg["seq"]
            self.requests += msg["solve"]
            if not (msg["solve"] or msg["fault"]):  # a fault's sample repeats the last tick
                ticks.append(msg)
        if ticks:
            self.trace.add_ticks(ticks)
            self.t = ticks[-1]["t"]
        while (sample := self.gains.try_recv()) is not None:
            self.received += 1
            try:
                msg = P.decode("gains", sample.payload.to_bytes())
            except P.ProtocolError:
                self.gains_rejected += 1
                continue
            self.trace.add_solve(msg["t0"], msg["wall_s"], msg["found"], msg["cost"],
                                 msg["iterations"], msg["status"])
        return self.received - before

    def settle(self, timeout: float, plans: bool) -> None:
        """Read what is still on its way after the loop stopped: for ``timeout`` [s], or with
        ``plans`` (the sim clock) until a plan came for every solve request seen, at most
        ``timeout``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.poll()
            if plans and len(self.trace.solves["solve_t"]) >= self.requests:
                return
            time.sleep(0.002)
        self.poll()


class RecordedTrace(TraceBuilder):
    """A :class:`~vicmpc.common.trace.TraceBuilder` whose ticks come from state samples, a
    batch at a time, as columns (arrays of the batch) rather than one value per tick."""

    def __init__(self):
        super().__init__()
        self.chunks: dict[str, list[np.ndarray]] = {name: [] for name in TICK_FIELDS}
        self.count = 0

    def __len__(self) -> int:
        return self.count

    def add_ticks(self, samples: list[dict]) -> None:
        """Append valid, recorded state samples (as :class:`.state_batch.StateBatch` gives
        them), in order."""
        start = 0
        for end in range(1, len(samples) + 1):  # runs of one (m, n): a reset may change m
            if end == len(samples) or (samples[end]["m"], samples[end]["n"]) != \
                    (samples[start]["m"], samples[start]["n"]):
                run = samples[start:end]
                for name in TICK_FIELDS:
                    self.chunks[name].append(_column(name, run))
                start = end
        self.count += len(samples)

    def arrays(self) -> dict[str, np.ndarray]:
        out = super().arrays()
        for name, chunks in self.chunks.items():
            if chunks:
                out[name] = np.concatenate(chunks)
        return out


def _column(name: str, samples: list[dict]) -> np.ndarray:
    """Trace field ``name`` of state samples of one m and n: (len(samples), *shape)."""
    values = [sample.get(name) for sample in samples]
    if name == "gain_source":
        return np.array([SOURCES.index(v) if v in SOURCES else 0 for v in values], np.int8)
    if name == "safety":
        return np.array([reflex_index(v or "") for v in values], np.int8)
    spec = MESSAGES["state"].get(name)
    if spec is None or spec.kind != "array":
        return np.array(values, dtype=float)  # t and the passivity terms (None: NaN)
    sizes = {"m": samples[0]["m"], "n": samples[0]["n"]}
    shape = tuple(sizes[d] if isinstance(d, str) else d for d in spec.shape)
    zero = bytes(8 * math.prod(shape))  # F_ext and wrench when none is applied
    values = [zero if v is None else v for v in values]
    if all(type(v) is bytes for v in values):
        return np.frombuffer(b"".join(values), dtype=WIRE_FLOAT).reshape(-1, *shape)
    return np.array([np.frombuffer(v, dtype=WIRE_FLOAT).reshape(shape)
                     if type(v) is bytes else v for v in values], dtype=float)


def write_run(trace: dict, info: dict, out: Path, plots: bool = True) -> dict:
    """trace.npz, metrics.json and (``plots``) the figures of a run into ``out``; the trace
    is compressed on a thread of its own meanwhile (zlib does not hold the interpreter)."""
    out.mkdir(parents=True, exist_ok=True)
    check_trace(trace)
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        written = pool.submit(write_trace, out / "trace.npz", trace)
        metrics = summarise(trace, info)
        metrics["info"] = info
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=json_default))
        if plots:
            from .plots import write_figures

            write_figures(trace, info, out)
        written.result()  # raises what writing raised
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
            if recorder.poll() < BATCH:  # let the next batch gather
                time.sleep(0.01)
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
