"""``vicmpc scenario run``: reset the loop, send a paper scenario's schedule and pushes, start
it and follow it to its end (recording it if asked)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from vicmpc.common.errors import VicmpcError
from vicmpc.common.inputs import output_dir
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import to_dict

from .link import Link
from .recorder import BATCH, Recorder, json_default, run_info, write_run


def cmd_scenario_run(args: argparse.Namespace) -> int:
    scenario = make_scenario(args.scenario, friction=args.friction)
    duration = scenario.duration if args.duration is None else args.duration
    if args.record:
        output_dir(args.record, "--record")  # before the run, not after
    link = Link(args)
    try:
        replies = link.query("reset", {"scenario": scenario.name, "strategy": args.strategy,
                                       "friction": scenario.friction, "start": False})
        loop = [r for r in replies if "clock" in r and r.get("service") != "mpc"]
        if not loop or not loop[0].get("ok"):
            raise VicmpcError(f"the loop did not reset: {replies}")
        clock = loop[0]["clock"]
        link.put("kref", t=0.0, start=0.0, schedule=to_dict(scenario.schedule))
        for push in scenario.pushes:
            if push.start < duration:
                link.put("wrench", t=0.0, wrench=push.wrench, frame="world", start=push.start,
                         duration=push.duration)
        recorder = Recorder(link) if args.record else None
        time.sleep(0.3)  # the schedule and the pushes reach the loop before it starts
        link.loop_reply("start", {"until": duration})  # the loop stops itself there
        started = last_report = last_progress = time.monotonic()
        t = previous = 0.0
        while t < duration - 1e-6:  # the loop's clock sums 1 ms steps: allow its round-off
            if recorder is not None:
                if recorder.poll() < BATCH:  # let the next batch gather
                    time.sleep(0.01)
                t = max(recorder.t, 0.0)
            else:
                time.sleep(0.2)
                t = float(link.loop_reply("config")["t"])
            if t > previous:
                previous, last_progress = t, time.monotonic()
            elif time.monotonic() - last_progress > args.timeout:
                raise VicmpcError(f"the loop made no progress for {args.timeout} s at t = {t}: "
                                  "see 'vicmpc status' and the service logs")
            if time.monotonic() - last_report > 5.0 and not args.quiet:
                print(f"  t = {t:6.2f} s", file=sys.stderr)
                last_report = time.monotonic()
        ran = time.monotonic() - started
        link.loop_reply("stop")
        if recorder is not None:
            recorder.settle(0.3, plans=clock == "sim")
    finally:
        link.close()
    result = {"scenario": scenario.name, "clock": clock, "t_end": t, "run_wall_s": ran,
              "realtime_factor": t / ran}
    if recorder is not None:
        writing = time.monotonic()
        trace = recorder.trace.arrays()
        keep = trace["t"] <= duration + 1e-9
        solves = trace["solve_t"] <= duration + 1e-9
        for name in list(trace):
            trace[name] = trace[name][solves if name.startswith("solve_") else keep]
        info = run_info(scenario.name, args.strategy, clock, scenario.friction, recorder)
        metrics = write_run(trace, info, Path(args.record), plots=not args.no_plots)
        result |= {"out": args.record, "ticks": int(keep.sum()), "missing": recorder.missing,
                   "error_last_5s": metrics["error_last_5s"], "solve": metrics["solve"],
                   "write_wall_s": time.monotonic() - writing}
    print(json.dumps(result, default=json_default))
    return 0
