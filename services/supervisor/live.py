"""Supervisor commands that talk to the running system over zenoh.

    vicmpc up / down               spawn / stop loop, MPC and the supervisor's watch process
                                   (all three, or those of --services, on this host)
    vicmpc status [--json]         services alive, rates, latencies, watchdog, rejections
    vicmpc fleet [--json]          the same for every robot on the network (see .fleet)
    vicmpc kref set|load           send a K_ref schedule (validated before anything is sent)
    vicmpc force apply             send an external wrench to the emulator
    vicmpc scenario run NAME       drive a paper scenario: reset, schedule, pushes, start
    vicmpc recover                 clear the loop's fault (a robot's reflex) and run again
    vicmpc record --out DIR        write trace.npz (the Foundation's format) from samples
    vicmpc watch                   the long-running health watcher (started by ``up``)
    vicmpc router                  a zenoh router (a session in router mode) for multi-host

The commands live in modules of their own (``lifecycle``, ``status``, ``senders``,
``recorder``, ``scenario_run``, ``daemons``; the session is ``link.Link``); this module names
them for ``cli`` and ``soak``.
"""

from .daemons import cmd_router, cmd_watch
from .fleet import SERVICES
from .lifecycle import cmd_down, cmd_up, parse_services
from .link import Link
from .recorder import cmd_record
from .scenario_run import cmd_scenario_run
from .senders import check_wrench, cmd_force, cmd_kref, cmd_recover
from .status import cmd_status

__all__ = ["SERVICES", "Link", "check_wrench", "cmd_down", "cmd_force", "cmd_kref", "cmd_record",
           "cmd_recover", "cmd_router", "cmd_scenario_run", "cmd_status", "cmd_up", "cmd_watch",
           "parse_services"]
