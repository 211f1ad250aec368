"""What ``vicmpc watch`` and ``vicmpc soak`` keep of status samples (services/supervisor/
watch.py): one entry per service of the system, whatever names forged samples give."""

import json
import subprocess
import sys
import time

import msgpack
import pytest
import zenoh

from vicmpc.common import protocol as P
from vicmpc.services.supervisor.watch import StatusAges, read_status

from .support.system import free_port


def _status(service: str, seq: int = 1) -> bytes:
    return P.encode("status", seq=seq, t=0.0, sender=f"{service}-1", service=service,
                    data={"running": True})


def test_only_the_services_of_the_system_on_their_own_keys_are_kept():
    ages = StatusAges("fr3")
    ages.receive("vicmpc/fr3/status/loop", _status("loop"), now=1.0)
    ages.receive("vicmpc/fr3/status/mpc", _status("mpc"), now=2.0)
    ages.receive("vicmpc/fr3/status/supervisor", _status("supervisor"), now=2.0)  # its own
    for i in range(1000):
        ages.receive(f"vicmpc/fr3/status/x{i}", _status("x" * 200 + str(i)), now=3.0)
    ages.receive("vicmpc/fr3/status/mpc", _status("loop"), now=3.0)  # the key says otherwise
    ages.receive("vicmpc/fr3/status/loop", _status("loop")[:-3], now=3.0)  # truncated
    ages.receive("vicmpc/fr3/status/loop",
                 msgpack.packb({"schema": P.SCHEMA, "service": "loop"}), now=3.0)
    assert ages.ages(now=4.0) == {"loop": 3.0, "mpc": 2.0}
    assert ages.rejections == {"status:service": 1001, "status:malformed": 1,
                               "status:missing": 1}


def test_read_status_names_what_is_wrong():
    assert read_status("a", "vicmpc/a/status/mpc", _status("mpc")) == ("mpc", {"running": True})
    with pytest.raises(P.ProtocolError) as info:
        read_status("a", "vicmpc/b/status/mpc", _status("mpc"))  # another robot's key
    assert info.value.reason == "service" and "not one of loop, mpc, supervisor" in str(info.value)


def _newest(heard, watch: subprocess.Popen, until, timeout: float = 30.0) -> dict:
    """The data of the watch's status samples until ``until(data)`` holds."""
    data, deadline = {}, time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert watch.poll() is None, watch.stderr.read()
        sample = heard.try_recv()
        if sample is None:
            time.sleep(0.02)
            continue
        data = P.decode("status", sample.payload.to_bytes())["data"]
        if until(data):
            return data
    raise AssertionError(f"the watch said {data}")


@pytest.mark.integration
def test_the_running_watch_keeps_no_forged_service_names():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    session = zenoh.open(config)  # the watch connects to it, as to a loop
    heard = session.declare_subscriber("vicmpc/fr3/status/supervisor",
                                       zenoh.handlers.RingChannel(1))
    watch = subprocess.Popen([sys.executable, "-m", "vicmpc.services.supervisor.cli", "watch",
                              "--period", "0.2", "--connect", endpoint],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _newest(heard, watch, lambda data: "last_status_age_s" in data)  # it hears us
        for i in range(400):  # forged names, each on its own key, and the loop's
            session.put("vicmpc/fr3/status/loop" if i % 2 else f"vicmpc/fr3/status/f{i}",
                        _status("loop", seq=i) if i % 2 else _status(f"forged-{i}"))
            time.sleep(0.002)
        data = _newest(heard, watch, lambda data: "loop" in data["last_status_age_s"]
                       and sum(data["rejections"].values()) >= 200)
    finally:
        watch.terminate()
        watch.wait(timeout=10)
        session.close()
    assert set(data["last_status_age_s"]) == {"loop"}
    assert data["rejections"] == {"status:service": 200}
