"""``vicmpc bench loop``: what one 1 kHz tick costs, part by part, in one process.

For the ``naive`` and the ``mpc`` strategy (the latter following plans that an in-process
optimiser solves every MPC period, outside the timed region), over scenario C:

- each part of a tick, timed alone in the order the loop runs them: task dynamics
  (Pinocchio's terms, the rotation maps, eq. 2), K_ref(t) and modes (eq. 6), gains (the
  strategy, eq. 14), torque and guards (eq. 3), observer (and the passivity terms), trace
  fields and state encoding (as the service's tick makes its sample: once the sampler has
  learnt the layout, what the sample takes from Python and the kernel's packing), plant
  step;
- the whole tick: :meth:`LoopService.tick` of the loop service on a real zenoh session (what
  the service does per tick except waiting for its deadline);
- the floor, at the same states: Pinocchio's ``computeAllTerms``, the frame Jacobian,
  ``computeMinverse`` and one MuJoCo step — what a tick cannot avoid.

Then the whole tick and the floor again, paced as the loop service paces them (a 1 ms period:
sleep, then spin the last ``--spin``; this process's scheduler and CPUs, not the service's),
the tick with and without ``--warm-caches`` on alternate periods: on a shared host a period's
wait evicts the tick's code and data from the caches, and these rows show what that costs
here.

Then the real-time factor of ``vicmpc sim`` (simulated seconds per wall second) for scenarios
A, B and C with ``mpc`` and ``naive``. The garbage collector is frozen and disabled while
timing, as in the loop process.
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from vicmpc.common.loopcore import TickResult
from vicmpc.common.mpc import MpcController, build_problem
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.simulator import run
from vicmpc.common.trace import tick_fields

from ..loop.arguments import SPIN
from ..loop.arguments import parser as loop_parser
from ..loop.main import LoopService
from ..transport import open_session

SCENARIO = "paper-fr3-contact"
PARTS = ("task dynamics", "K_ref(t) and modes", "gains", "torque and guards", "observer",
         "trace fields", "state encoding", "plant step")


def _percentiles(name: str, strategy: str, seconds: np.ndarray) -> dict:
    us = np.asarray(seconds) * 1e6
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    return {"name": name, "strategy": strategy, "p50_us": float(p50), "p99_us": float(p99),
            "p999_us": float(p999), "max_us": float(us.max())}


def _service(strategy: str) -> LoopService:
    """A loop service on its own zenoh session (peer, no links), running at once."""
    args = loop_parser().parse_args(["--scenario", SCENARIO, "--strategy", strategy,
                                     "--clock", "realtime", "--listen", "tcp/127.0.0.1:0"])
    args.friction, args.autostart = None, True
    return LoopService(args, open_session(args, listens_by_default=True))


def _feed_plan(service: LoopService, controller: MpcController | None) -> None:
    """At an MPC sample instant, solve in-process and hand the plan to the strategy."""
    core, state = service.core, service.plant_state
    problem = build_problem(service.scenario.mpc, state.t, core.state.x_err, core.state.xd_err,
                            core.state.Lambda, core.F_ext_hat, core.kref, core.modes.H)
    service.strategy.accept(controller.solve(problem))


def _time_ticks(strategy: str, ticks: int, paced: int) -> tuple[list[dict], list[dict],
                                                                np.ndarray]:
    """Rows for the parts and the whole tick of one strategy, rows for its ``paced`` ticks
    (warm and not); the states it visited."""
    service = _service(strategy)
    controller = MpcController(service.scenario.mpc) if strategy == "mpc" else None
    if controller is not None:
        controller.build(service.m)
    period = service.period_ticks
    parts = {name: np.zeros(ticks) for name in PARTS}
    whole = np.zeros(ticks)
    states = np.zeros((ticks, 2, service.scenario.robot.n))
    clock = time.perf_counter
    try:
        for k in range(ticks):
            if controller is not None and k % period == 0 and k > 0:
                _feed_plan(service, controller)
            plant_state = service.plant_state
            states[k] = plant_state.q, plant_state.qd
            if k % 2:  # alternate: the whole tick, or the same tick part by part
                t0 = clock()
                service.tick()
                whole[k] = clock() - t0
                continue
            whole[k] = np.nan
            _time_parts(service, parts, k, clock)
        paced_rows = _time_paced(service, controller, paced)
    finally:
        service.session.close()
    rows = [_percentiles(name, strategy, v[::2]) for name, v in parts.items()]
    rows.append(_percentiles("tick", strategy, whole[~np.isnan(whole)]))
    return rows, paced_rows, states


def _time_paced(service: LoopService, controller: MpcController | None,
                ticks: int) -> list[dict]:
    """Whole ticks on the service's own waits (1 ms period), warming on every other one; a
    tick after an in-process solve counts in neither (the solve, not the wait, evicted)."""
    period, dt = service.period_ticks, service.scenario.robot.dt
    times = {False: [], True: []}
    clock = time.perf_counter
    deadline = clock() + dt
    for k in range(ticks):
        solved = controller is not None and service.k % period == 0
        if solved:
            _feed_plan(service, controller)
        service.warming = warm = bool(k % 2)
        deadline = service._wait_until(deadline, dt)
        t0 = clock()
        service.tick()
        if not solved:
            times[warm].append(clock() - t0)
        deadline += dt
    return [{**_percentiles("tick", service.strategy_name, np.array(times[warm])),
             "warm_caches": warm} for warm in (False, True)]


def _time_parts(service: LoopService, parts: dict, k: int, clock) -> None:
    """One tick of the service, its parts timed one by one (the order of LoopService.tick)."""
    core, plant_state = service.core, service.plant_state
    marks = [clock()]
    core.task_dynamics(plant_state)
    marks.append(clock())
    core.reference_modes(plant_state.t)
    marks.append(clock())
    gains = core.strategy.gains(plant_state.t, core.modes, core.K_ref)
    marks.append(clock())
    tau = core.command(plant_state, gains)
    marks.append(clock())
    core.observe(plant_state, tau)
    marks.append(clock())
    result = TickResult(tau, gains, core.K_ref, core.modes.v, core.F_ext_hat)
    wrench = service.wrench_board.at(plant_state.t)
    if service.sampler is not None and service.sampler.ready:  # as the service's tick does
        inputs = service._sample_inputs(result, wrench)
        marks.append(clock())
        service._publish_sample(*inputs)
    else:
        fields = tick_fields(core, plant_state, result, wrench)
        marks.append(clock())
        service.encode_state(fields, solve=False)
    marks.append(clock())
    service.step_plant(tau, wrench)
    marks.append(clock())
    for name, start, end in zip(PARTS, marks[:-1], marks[1:], strict=True):
        parts[name][k] = end - start


def _floor(states: np.ndarray, paced: bool = False) -> dict:
    """Pinocchio's computeAllTerms + frame Jacobian + M⁻¹ and one MuJoCo step per state;
    ``paced``: one every 1 ms (a sleep, then a spin of the loop's default ``--spin``)."""
    scenario = make_scenario(SCENARIO)
    robot = scenario.robot
    model, data = robot.pin_model, robot.pin_model.createData()
    mj_model = robot.mj_model
    mj_data = mujoco.MjData(mj_model)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    times = np.zeros(len(states))
    clock = time.perf_counter
    deadline = clock()
    for k, (q, qd) in enumerate(states):
        mj_data.qpos[:], mj_data.qvel[:] = q, qd
        if paced:
            deadline += robot.dt
            time.sleep(max(0.0, deadline - SPIN - clock()))
            while clock() < deadline:
                pass
        t0 = clock()
        pin.computeAllTerms(model, data, q, qd)
        pin.getFrameJacobian(model, data, robot.ee_frame, lwa)
        pin.computeMinverse(model, data, q)
        mujoco.mj_step(mj_model, mj_data)
        times[k] = clock() - t0
    us = times * 1e6
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99))}


def _sim_speed(scenarios: tuple[str, ...]) -> list[dict]:
    rows = []
    for name in scenarios:
        for strategy in ("mpc", "naive"):
            scenario = make_scenario(name)
            t0 = time.perf_counter()
            result = run(scenario, strategy)
            wall = time.perf_counter() - t0
            sim_s = float(result.trace["t"][-1])
            rows.append({"scenario": name, "strategy": strategy, "sim_s": sim_s,
                         "wall_s": wall, "realtime_factor": sim_s / wall})
            print(f"  sim {name:<18} {strategy:<6} {sim_s:5.1f} s in {wall:6.2f} s: "
                  f"{sim_s / wall:5.1f}× real time", flush=True)
    return rows


def run_bench(quick: bool, ticks: int | None = None,
              sim_scenarios: tuple[str, ...] | None = None) -> dict:
    """The report: ``rows`` (parts and whole tick per strategy), ``floor``, ``paced`` (whole
    ticks warmed and not, and the floor, one every period), ``sim``."""
    ticks = ticks or (3000 if quick else 10_000)
    paced_ticks = ticks // 2
    rows, paced, floors, paced_floors = [], [], [], []
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for strategy in ("naive", "mpc"):
            strategy_rows, paced_rows, states = _time_ticks(strategy, ticks, paced_ticks)
            rows += strategy_rows
            paced += paced_rows
            floors.append(_floor(states))
            paced_floors.append(_floor(states[:paced_ticks], paced=True))
    finally:
        gc.enable()
    floor = _median_floor(floors)
    for row in rows:
        if row["name"] == "tick":
            row["ratio_to_floor_p50"] = row["p50_us"] / floor["p50_us"]
    if sim_scenarios is None:
        sim_scenarios = (SCENARIO,) if quick else ("paper-1dof", "paper-fr3", SCENARIO)
    sim = _sim_speed(sim_scenarios)
    pace = {"period_s": make_scenario(SCENARIO).robot.dt, "spin_s": SPIN, "ticks": paced_ticks,
            "rows": paced, "floor": _median_floor(paced_floors)}
    return {"rows": rows, "floor": floor, "paced": pace, "sim": sim,
            "ticks": ticks, "scenario": SCENARIO}


def _median_floor(floors: list[dict]) -> dict:
    return {key: float(np.median([f[key] for f in floors])) for key in ("p50_us", "p99_us")}


def _print(report: dict) -> None:
    print(f"{'part':<22}{'strategy':<9}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}  [µs]")
    for r in report["rows"]:
        print(f"{r['name']:<22}{r['strategy']:<9}{r['p50_us']:9.1f}{r['p99_us']:9.1f}"
              f"{r['p999_us']:9.1f}{r['max_us']:9.1f}")
    f = report["floor"]
    print(f"{'floor':<31}{f['p50_us']:9.1f}{f['p99_us']:9.1f}")
    for r in report["rows"]:
        if r["name"] == "tick":
            print(f"tick / floor ({r['strategy']}): {r['ratio_to_floor_p50']:.2f}× at the median")
    pace = report["paced"]
    print(f"paced as the loop service: a {pace['period_s'] * 1e3:g} ms period, sleep then a "
          f"{pace['spin_s'] * 1e3:g} ms spin, {pace['ticks']} ticks per strategy")
    for r in pace["rows"]:
        label = f"tick, warm caches {'on' if r['warm_caches'] else 'off'}"
        print(f"{label:<22}{r['strategy']:<9}{r['p50_us']:9.1f}{r['p99_us']:9.1f}"
              f"{r['p999_us']:9.1f}{r['max_us']:9.1f}")
    f = pace["floor"]
    print(f"{'floor':<31}{f['p50_us']:9.1f}{f['p99_us']:9.1f}")


def cmd_bench_loop(args: argparse.Namespace) -> int:
    print(f"vicmpc bench loop: {SCENARIO}, {3000 if args.quick else 10_000} ticks per "
          "strategy", flush=True)
    report = run_bench(args.quick)
    _print(report)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 0
