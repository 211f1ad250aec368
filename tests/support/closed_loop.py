"""The loop's core run tick by tick in the test's process, a strategy gone wrong, a plant
with a shorter step, random plant states near a scenario's start."""

from pathlib import Path

import numpy as np

from vicmpc.common.plant import PlantState
from vicmpc.common.robot import load_robot
from vicmpc.common.scenarios import Scenario


class NonFiniteStrategy:
    """A strategy gone wrong: NaN gains, so a non-finite torque (for the guards' tests)."""

    name = "broken"

    def gains(self, t, modes, K_ref):
        from vicmpc.common.strategies import Gains

        nan = np.full_like(K_ref, np.nan)
        return Gains(nan, nan, modes.v, modes.v, "reference")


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


def random_states(scenario, count, seed):
    """``count`` plant states near the scenario's start, 13 ms apart (seeded)."""
    rng = np.random.default_rng(seed)
    n = scenario.robot.n
    for k in range(count):
        q = scenario.q0 + rng.normal(0.0, 0.05, n)
        qd = rng.normal(0.0, 0.5, n)
        yield PlantState(t=0.013 * k, q=q, qd=qd, tau=np.zeros(n))
