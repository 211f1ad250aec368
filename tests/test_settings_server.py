"""The loop's cmd/settings queryable (services/loop/settings_server.py), over real zenoh."""

import msgpack
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.kref import TimedSchedule
from vicmpc.common.loop_settings import read_settings
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import from_dict
from vicmpc.services.loop.settings_server import SettingsServer, Snapshot

from .support.zenoh_io import wait_reachable

KEY = P.key("fr3", "cmd/settings")


def _ask(session: zenoh.Session) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(KEY, payload=msgpack.packb({}),
                                                          timeout=2.0) if r.ok is not None]


def _snapshot(scenario, store: TimedSchedule, t: float) -> Snapshot:
    return Snapshot(store.version, t, scenario.name, scenario.task.m, scenario.mpc,
                    store.entries())


def test_answers_the_snapshot_offered_last_and_nothing_before(peer_sessions):
    loop_side, mpc_side = peer_sessions
    server = SettingsServer("loop-42")
    queryable = loop_side.declare_queryable(KEY, server)
    # declared after the server's on the same session, so it reaches the other one after it
    probe = loop_side.declare_queryable(f"{KEY}/probe", lambda query: query.reply(query.key_expr,
                                                                                  b""))
    wait_reachable(mpc_side, f"{KEY}/probe")
    scenario = make_scenario("paper-fr3-contact")
    store = TimedSchedule(scenario.schedule)
    try:
        assert _ask(mpc_side) == [] and server.version is None
        server.offer(_snapshot(scenario, store, 1.25))
        first = read_settings(_ask(mpc_side)[0])
        assert (first.sender, first.version, first.kref.ids()) == ("loop-42", 0, [0])
        ident = store.add(2.0, from_dict({"kind": "constant", "K": 700.0}, m=6))
        assert read_settings(_ask(mpc_side)[0]).version == 0  # not offered yet
        server.offer(_snapshot(scenario, store, 2.5))
        payload = _ask(mpc_side)[0]
        second = read_settings(payload)
        assert second.version == store.version and second.kref.ids() == [0, ident]
        assert P.decode("settings", payload)["t"] == 2.5  # the loop's time at that version
        assert second.kref.at(3.0)[0, 0] == 700.0
        assert _ask(mpc_side) == [payload]  # encoded once per version
        assert server.replies == 4
    finally:
        probe.undeclare()
        queryable.undeclare()
