"""The MPC's link to its loop (services/mpc/loop_link.py): fetched settings, held by (sender,
version); answers from another loop or unreadable ones are refused and counted."""


import msgpack
import pytest

from vicmpc.common import protocol as P
from vicmpc.services.mpc.loop_link import LoopSender, SettingsLink

KEY = P.key("fr3", "cmd/settings")


@pytest.fixture
def loop_side(loop_settings):
    """The listener session answering cmd/settings as loop-1 at version 0, and the other."""
    return loop_settings("paper-fr3-contact")


def test_fetch_holds_the_loop_s_answer_by_sender_and_version(loop_side):
    _, mpc = loop_side
    link = SettingsLink(mpc, "fr3", timeout=2.0)
    assert not link.current("loop-1", 0)
    settings = link.fetch(None)
    assert settings is link.held and settings.sender == "loop-1"
    assert link.current("loop-1", 0) and not link.current("loop-1", 1)
    assert not link.current("loop-2", 0)
    assert link.round_trip.summary()["count"] == 1
    assert link.fetch("loop-1") is not None and link.rejections == {}


def test_an_answer_from_another_loop_or_unreadable_is_refused(loop_side):
    loop, mpc = loop_side
    stray = loop.declare_queryable(KEY, lambda q: q.reply(q.key_expr, msgpack.packb([1, 2])))
    try:
        link = SettingsLink(mpc, "fr3", timeout=1.0)
        assert link.fetch("loop-9") is None and link.held is None
        assert link.rejections["settings:sender"] == 1
        assert link.rejections["settings:malformed"] == 1
        assert link.fetch("loop-1").sender == "loop-1"  # the stray one does not get in the way
    finally:
        stray.undeclare()


def test_no_loop_no_settings_within_the_timeout(peer_sessions):
    link = SettingsLink(peer_sessions[1], "fr3", timeout=0.2)
    assert link.fetch(None) is None and link.held is None


def test_the_mpc_follows_the_announced_loop_only():
    loop = LoopSender()
    assert loop.accept("loop-1")  # the first sender, before any status
    assert not loop.accept("evil")
    loop.announce("loop-2")  # a restarted loop's first status
    assert loop.accept("loop-2") and not loop.accept("loop-1")
