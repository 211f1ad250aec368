"""The systemd units of deploy/systemd: each ExecStart is a command line its program takes,
with every value of the flag variables that the env templates offer (set or commented)."""

import re
import shlex
from pathlib import Path

import pytest

from vicmpc.services.loop.arguments import parser as loop_parser
from vicmpc.services.mpc.arguments import parse_arguments as parse_mpc
from vicmpc.services.plant_flags import choose_clock
from vicmpc.services.supervisor.cli import parser as cli_parser

from .support import REPO

UNITS = sorted((REPO / "deploy" / "systemd").glob("*.service"))


def _parse_loop(argv: list[str]):
    """The loop's flags as its main takes them (the clock chosen from the plant)."""
    args = loop_parser().parse_args(argv)
    args.clock = choose_clock(args.plant, args.clock, args.robot_ip)
    return args


#: each program's parse, with its checks after parsing (an error exits: a test error)
PARSE = {"vicmpc-loop": _parse_loop, "vicmpc-mpc": parse_mpc,
         "vicmpc": lambda argv: cli_parser().parse_args(argv)}
TEMPLATES = [REPO / "deploy" / "systemd" / "vicmpc.env", REPO / "deploy" / "systemd" / "mpc.env",
             REPO / "deploy" / "secure" / "zenoh.env"]


def _offered(variable: str) -> list[str]:
    """The values the templates give ``variable``, set or commented, and the empty one."""
    values = {""}
    for template in TEMPLATES:
        for line in template.read_text().splitlines():
            match = re.fullmatch(rf"#?{variable}=(.*)", line.strip())
            if match:
                values.add(match.group(1))
    return sorted(values)


def _exec_start(unit: Path) -> str:
    lines = [line for line in unit.read_text().splitlines() if line.startswith("ExecStart=")]
    assert len(lines) == 1, unit.name
    return lines[0].removeprefix("ExecStart=").replace("%i", "fr3").replace("${ROBOT_IP}",
                                                                           "172.16.0.2")


@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
def test_every_unit_starts_a_command_its_program_takes(unit):
    command = _exec_start(unit)
    variables = re.findall(r"\$(VICMPC_[A-Z_]+)", command)
    for variable in variables:
        assert f"Environment={variable}=" in unit.read_text(), (unit.name, variable)
    combinations = [{}]
    for variable in variables:
        combinations = [{**c, variable: value} for c in combinations
                        for value in _offered(variable)]
    for values in combinations:
        line = command
        for variable, value in values.items():
            line = line.replace(f"${variable}", value)
        argv = shlex.split(line)
        PARSE[Path(argv[0]).name](argv[1:])


def test_the_mpc_unit_takes_its_solver_from_its_env_file():
    unit = REPO / "deploy" / "systemd" / "vicmpc-mpc@.service"
    assert "EnvironmentFile=-/etc/vicmpc/mpc.env" in unit.read_text()
    assert "--solver fast-multistart" in _offered("VICMPC_MPC_FLAGS")
    line = _exec_start(unit).replace("$VICMPC_ZENOH", "").replace("$VICMPC_MPC_FLAGS",
                                                                  "--solver fast-multistart")
    assert parse_mpc(shlex.split(line)[1:]).solver == "fast-multistart"
