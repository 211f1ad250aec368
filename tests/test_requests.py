"""The MPC's sim-clock solve requests, picked out of state samples on zenoh's thread."""

import time

from vicmpc.common import protocol as P
from vicmpc.services.mpc.requests import SolveRequests

from .support.payloads import state_payload


def _wait_for(predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)


def test_only_solve_requests_are_kept_in_order(peer_sessions):
    listener, other = peer_sessions
    requests = SolveRequests()
    subscriber = other.declare_subscriber("t/state", requests)
    publisher = listener.declare_publisher("t/state")
    time.sleep(0.3)  # the subscription reaches the publisher
    assert requests.take(timeout=0.05) is None  # nothing yet: waits, then None
    for seq in range(1, 31):
        publisher.put(state_payload(seq, solve=seq % 10 == 0))
    publisher.put(b"\x93not a map")
    _wait_for(lambda: requests.rejections)
    taken = [P.unpack(requests.take(timeout=1.0))["seq"] for _ in range(3)]
    assert taken == [10, 20, 30]
    assert requests.take(timeout=0.05) is None
    assert requests.rejections == {"state:malformed": 1}
    subscriber.undeclare()


def test_a_full_queue_drops_the_oldest_counted(peer_sessions):
    listener, other = peer_sessions
    requests = SolveRequests(capacity=2)
    subscriber = other.declare_subscriber("t/state", requests)
    publisher = listener.declare_publisher("t/state")
    time.sleep(0.3)
    for seq in range(1, 5):
        publisher.put(state_payload(seq, solve=True))
    _wait_for(lambda: requests.rejections["state:overflow"] == 2)
    assert [P.unpack(requests.take(timeout=1.0))["seq"] for _ in range(2)] == [3, 4]
    assert requests.rejections == {"state:overflow": 2}
    subscriber.undeclare()
