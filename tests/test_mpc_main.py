"""The MPC service's state across a reset (services/mpc/main.py)."""

from vicmpc.services.mpc.arguments import parse_arguments
from vicmpc.services.mpc.main import MpcService

from .support.zenoh_io import PayloadSample


def test_a_reset_keeps_the_plans_numbers_rising_and_starts_the_counts_afresh(peer_sessions):
    """cmd/reset reaches the loop and the MPC in either order; the loop forgets the MPC's
    sequence at its own reset, so plans numbered from 1 again after the MPC's reset would be
    replays to a loop that saw one of the old numbers in between. The counts and refusals in
    status/mpc are the run's own, as the loop's."""
    session, _ = peer_sessions
    service = MpcService(parse_arguments(["--settings-timeout", "0.01"]), session)
    service.seq = 41
    service.counts["solves"] = 3
    service.rejections["state:replay"] = 2
    service.link.rejections["settings:sender"] = 1
    service.requests(PayloadSample(b"\xc1"))  # a solve request that is no msgpack
    assert service.requests.rejections == {"state:malformed": 1}
    service.reset()
    assert service.seq == 41 and service.counts == {}
    assert not service.rejections and not service.link.rejections
    service.requests(PayloadSample(b"\xc1"))
    assert service._requests_refused() - service._requests_before == {"state:malformed": 1}
