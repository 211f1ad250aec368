"""Zenoh configuration from the flags: every service is given the same ones (``vicmpc up``)."""

import argparse
import json
import subprocess
import sys

from vicmpc.services.transport import (
    DEFAULT_ENDPOINT,
    add_zenoh_arguments,
    make_config,
    service_endpoints,
)

from .support import REPO
from .support.system import free_port

X, R = "tcp/127.0.0.1:17001", "tcp/10.0.0.1:7447"


def _flags(**given) -> argparse.Namespace:
    """The flags as add_zenoh_arguments parses them, with ``given`` replaced."""
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    return argparse.Namespace(**{**vars(parser.parse_args([])), **given})


def _endpoints(config, name: str):
    return json.loads(config.get_json(f"{name}/endpoints"))


def test_without_flags_the_loop_listens_and_the_others_connect_to_it():
    assert service_endpoints(_flags(), listener=True) == ([DEFAULT_ENDPOINT], [])
    assert service_endpoints(_flags(), listener=False) == ([], [DEFAULT_ENDPOINT])


def test_the_same_listen_and_connect_flags_suit_the_listener_and_the_others():
    flags = _flags(listen=[X], connect=[X])
    assert service_endpoints(flags, listener=True) == ([X], [])  # not to itself
    assert service_endpoints(flags, listener=False) == ([], [X])
    assert service_endpoints(_flags(listen=[X]), listener=False) == ([], [X])
    assert service_endpoints(_flags(listen=[X], connect=[R]), listener=True) == ([X], [R])


def test_a_client_connects_and_never_listens():
    for listens in (True, False):
        config = make_config(_flags(mode="client", connect=[R], listen=[X]), listens)
        assert json.loads(config.get_json("mode")) == "client"
        assert _endpoints(config, "connect") == [R]
        assert X not in json.dumps(_endpoints(config, "listen"))


def test_a_client_config_file_keeps_its_lease_and_takes_the_router_from_the_flags():
    path = REPO / "deploy" / "zenoh" / "zenoh-multihost-client.json5"
    config = make_config(_flags(config=str(path), connect=[R]), listens_by_default=True)
    assert json.loads(config.get_json("mode")) == "client"
    assert _endpoints(config, "connect") == [R]
    assert json.loads(config.get_json("transport/link/tx/lease")) == 1000
    untouched = make_config(_flags(config=str(path)), listens_by_default=False)
    assert _endpoints(untouched, "connect") == ["tcp/ROUTER_HOST:7447"]


def test_the_router_listens_on_its_flags():
    config = make_config(_flags(mode="router", listen=[X]), listens_by_default=True)
    assert _endpoints(config, "listen") == [X]


#: One end of a two-process exchange of 8 kB samples (argv: role, endpoint, shared memory on
#: or off); prints whether the process then maps one of zenoh's /dev/shm pools.
_PEER = """
import argparse, sys, time
from pathlib import Path
import zenoh
from vicmpc.services.transport import add_zenoh_arguments, make_config
role, endpoint, shm = sys.argv[1:]
parser = argparse.ArgumentParser()
add_zenoh_arguments(parser)
flags = parser.parse_args(["--listen" if role == "pub" else "--connect", endpoint])
config = make_config(flags, listens_by_default=role == "pub")
if shm == "on":
    config.insert_json5("transport/shared_memory/enabled", "true")
session = zenoh.open(config)
got = []
if role == "pub":
    pub = session.declare_publisher("vicmpc/test/big")
    ack = session.declare_subscriber("vicmpc/test/ack", got.append)
    while not got:
        pub.put(bytes(8192))
        time.sleep(0.05)
else:
    ack = session.declare_publisher("vicmpc/test/ack")
    sub = session.declare_subscriber("vicmpc/test/big", got.append)
    while not got:
        time.sleep(0.05)
    for _ in range(10):
        ack.put(b"ok")
        time.sleep(0.05)
maps = Path("/proc/self/maps").read_text()
print("mapped" if ".zenoh" in maps else "none", flush=True)
session.close()
"""


def _exchange(shm: str) -> tuple[str, str]:
    """What the publisher and the subscriber print after 8 kB samples crossed between them."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    pub = subprocess.Popen([sys.executable, "-c", _PEER, "pub", endpoint, shm],
                           stdout=subprocess.PIPE, text=True)
    sub = subprocess.Popen([sys.executable, "-c", _PEER, "sub", endpoint, shm],
                           stdout=subprocess.PIPE, text=True)
    try:
        return (sub.communicate(timeout=60)[0].strip(), pub.communicate(timeout=60)[0].strip())
    finally:
        for process in (pub, sub):
            process.kill()


def test_no_shared_memory_pool_appears_with_messages_above_zenohs_threshold():
    # with zenoh's shared memory on, a put above 3072 bytes maps a 16 MiB pool into both
    # processes in the middle of a run (the control); the services' configuration has it off
    assert _exchange("on") == ("mapped", "mapped")
    assert _exchange("off") == ("none", "none")


def test_every_zenoh_file_turns_shared_memory_off():
    files = sorted((REPO / "deploy" / "zenoh").glob("*.json5"))
    assert len(files) >= 4
    for config in [make_config(_flags(), True), make_config(_flags(), False)] + [
            make_config(_flags(config=str(path)), True) for path in files]:
        assert json.loads(config.get_json("transport/shared_memory/enabled")) is False
