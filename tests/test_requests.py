"""The MPC's intake of state samples on zenoh's thread: the sim clock's solve requests, the
realtime clock's newest sample."""

import threading
import time

from vicmpc.common import protocol as P
from vicmpc.services.mpc.requests import NewestState, SolveRequests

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


def test_the_realtime_intake_keeps_the_newest_and_forget_waits_for_a_later_one(peer_sessions):
    listener, other = peer_sessions
    states = NewestState()
    subscriber = other.declare_subscriber("t/state", states)
    publisher = listener.declare_publisher("t/state")
    time.sleep(0.3)
    assert states.take(timeout=0.05) is None
    for seq in range(1, 6):
        publisher.put(state_payload(seq))
    time.sleep(0.3)  # all five delivered
    assert P.unpack(states.take(timeout=1.0).payload.to_bytes())["seq"] == 5
    assert states.take(timeout=0.05) is None  # taken: the same sample is not given twice

    publisher.put(state_payload(6))
    time.sleep(0.3)
    states.forget()  # what arrived during an optimiser's rest is not solved
    assert states.take(timeout=0.05) is None
    later = threading.Timer(0.1, publisher.put, args=(state_payload(7),))
    later.start()
    started = time.monotonic()
    taken = states.take(timeout=2.0)  # wakes when the next sample arrives
    assert P.unpack(taken.payload.to_bytes())["seq"] == 7
    assert 0.05 < time.monotonic() - started < 1.5
    later.join()
    subscriber.undeclare()
