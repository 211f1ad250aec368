"""The secure profile (services/security.py, ``--secure``).

The attack test brings the system up under ``--secure`` in the simulated clock (deterministic)
and records a short scenario twice: once undisturbed and once while strangers (plain TCP, TLS
without a client certificate, a certificate from another CA) and a client holding the
observer's credentials put forged, otherwise valid ``gains``, ``kref``, ``wrench``, ``state``
and ``status/loop`` samples and query ``cmd/*``. The second trace must equal the first and the
loop's and the MPC's counters must not move beyond what the run itself adds.
"""

import argparse
import json
import shutil
import subprocess
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import Constant, evaluate, to_dict
from vicmpc.services.security import IDENTITIES, SENDS, access_control
from vicmpc.services.transport import add_zenoh_arguments, has_peers, make_config

from .support.system import System

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "paper-fr3-contact"
COMPARED = ("t", "x_err", "xd_err", "K_d", "D_d", "K_ref", "tau", "q", "F_ext_hat", "v", "xi")


def _make_credentials(directory: Path) -> Path:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed (deploy/secure/make-credentials.sh needs it)")
    subprocess.run(["bash", str(ROOT / "deploy/secure/make-credentials.sh"), str(directory)],
                   check=True, capture_output=True, timeout=60)
    return directory


@pytest.fixture(scope="module")
def credentials(tmp_path_factory):
    return _make_credentials(tmp_path_factory.mktemp("credentials"))


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    return parser.parse_args(list(argv))


# -- configuration (no processes) --------------------------------------------------------------


def test_acl_allows_only_the_listed_sends_and_reads_for_everyone():
    acl = access_control("fr3")
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {i: [i] for i in IDENTITIES}
    allowed: dict[str, set[tuple[str, str]]] = {i: set() for i in IDENTITIES}
    for policy in acl["policies"]:
        for rule_id in policy["rules"]:
            rule = rules[rule_id]
            if rule["flows"] != ["ingress"]:
                continue
            for subject in policy["subjects"]:
                allowed[subject] |= {(m, k) for m in rule["messages"] for k in rule["key_exprs"]}
    reads = {(m, "vicmpc/fr3/**") for m in ("declare_subscriber",
                                             "declare_liveliness_subscriber", "liveliness_query")}
    assert allowed["observer"] == reads
    assert ("put", "vicmpc/fr3/gains") in allowed["mpc"]
    assert ("put", "vicmpc/fr3/state") in allowed["loop"]
    assert ("query", "vicmpc/fr3/cmd/*") in allowed["supervisor"]
    # the MPC asks the loop for its settings and schedules; it may not command anything
    assert {(m, k) for m, k in allowed["mpc"] if m == "query"} == {
        ("query", "vicmpc/fr3/cmd/settings")}
    puts = {i: {k for m, k in allowed[i] if m == "put"} for i in IDENTITIES}
    assert puts["loop"] & puts["mpc"] == set() and puts["supervisor"] & puts["loop"] == set()
    assert {k.rsplit("/", 1)[-1] for k in puts["supervisor"]} == {"kref", "wrench",
                                                                  "supervisor"}
    assert set(SENDS) == set(IDENTITIES)


def test_secure_config_is_tls_only_with_the_identity_s_certificate(credentials):
    config = make_config(_args("--secure", str(credentials), "--identity", "observer"), False)
    tls = json.loads(config.get_json("transport/link/tls"))
    assert tls["enable_mtls"] and tls["verify_name_on_connect"]
    assert tls["connect_certificate"] == str(credentials / "observer/cert.pem")
    assert json.loads(config.get_json("transport/link/protocols")) == ["tls"]
    assert json.loads(config.get_json("connect/endpoints")) == ["tls/127.0.0.1:7447"]
    loop = make_config(_args("--secure", str(credentials), "--identity", "loop"), True)
    assert json.loads(loop.get_json("listen/endpoints")) == ["tls/127.0.0.1:7447"]
    assert json.loads(loop.get_json("access_control/default_permission")) == "deny"
    # the written-out embedded defaults turn into their TLS twins
    client = ROOT / "deploy/zenoh/zenoh-client.json5"
    config = make_config(_args("--secure", str(credentials), "--config", str(client)), False)
    assert json.loads(config.get_json("connect/endpoints")) == ["tls/127.0.0.1:7447"]
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/127.0.0.1:0"]


@pytest.mark.parametrize("argv, message", [
    (["--connect", "tcp/127.0.0.1:7447"], "TLS only"),
    (["--mode", "router"], "zenoh peer"),
    (["--config", str(ROOT / "deploy/zenoh/zenoh-multihost-client.json5")], "zenoh peer"),
    (["--identity", "nobody"], None),
])
def test_secure_refuses_what_would_bypass_it(credentials, argv, message, capsys):
    if message is None:  # argparse refuses an unknown identity
        with pytest.raises(SystemExit):
            _args("--secure", str(credentials), *argv)
        assert "invalid choice" in capsys.readouterr().err
        return
    with pytest.raises(VicmpcError, match=message):
        make_config(_args("--secure", str(credentials), *argv), False)


def test_missing_credentials_name_the_file_and_the_script(tmp_path):
    (tmp_path / "ca.pem").write_text("x")
    with pytest.raises(VicmpcError, match=r"mpc/cert.pem is missing.*make-credentials.sh"):
        make_config(_args("--secure", str(tmp_path), "--identity", "mpc"), False)


# -- the attack ----------------------------------------------------------------------------------


class SecureSystem(System):
    """The integration tests' system, under --secure (the CLI acts as the supervisor)."""

    def __init__(self, tmp_path, clock, credentials):
        super().__init__(tmp_path, clock)
        self.endpoint = f"tls/127.0.0.1:{self.port}"
        self.credentials = credentials

    def zenoh_flags(self):
        return ["--connect", self.endpoint, "--secure", str(self.credentials)]

    def identity_session(self, directory: Path, identity: str) -> zenoh.Session:
        """A session configured by the product's own --secure code path."""
        args = _args("--connect", self.endpoint, "--secure", str(directory),
                     "--identity", identity)
        return zenoh.open(make_config(args, False))

    def stranger_sessions(self, rogue: Path) -> dict[str, zenoh.Session]:
        """Plain TCP, TLS without a client certificate, and a supervisor certificate signed
        by another CA (while trusting the real one)."""
        def peer(endpoint: str, tls: dict | None = None) -> zenoh.Session:
            config = zenoh.Config()
            config.insert_json5("mode", '"peer"')
            config.insert_json5("scouting/multicast/enabled", "false")
            config.insert_json5("listen/endpoints", "[]")
            config.insert_json5("connect/endpoints", json.dumps([endpoint]))
            if tls:
                config.insert_json5("transport/link/tls", json.dumps(tls))
            return zenoh.open(config)

        ca = str(self.credentials / "ca.pem")
        return {
            "plain_tcp": peer(f"tcp/127.0.0.1:{self.port}"),
            "tls_without_certificate": peer(self.endpoint, {"root_ca_certificate": ca}),
            "other_ca_supervisor": peer(self.endpoint, {
                "root_ca_certificate": ca,
                "connect_certificate": str(rogue / "supervisor/cert.pem"),
                "connect_private_key": str(rogue / "supervisor/key.pem")}),
        }


class Attacker:
    """Forges valid samples from what the observer reads and sends them from every session.

    The sends never wait (queries are collected at the end), so they are dense while the loop
    runs; ``during_run`` counts the rounds between the first and the last state sample seen.
    As a control, the supervisor's session puts one valid wrench that starts long after the run
    (so the trace is the same): it must arrive and be counted.
    """

    def __init__(self, observer: zenoh.Session, strangers: dict[str, zenoh.Session],
                 supervisor: zenoh.Session):
        self.observer, self.strangers = observer, strangers
        self.control = supervisor.declare_publisher(P.key("fr3", "wrench"))
        self.control_sent = False
        scenario = make_scenario(SCENARIO)
        self.mpc = scenario.mpc
        self.kref = to_dict(Constant(3.0 * evaluate(scenario.schedule, 0.0)))
        self.latest: dict | None = None
        self.mpc_sender = "mpc-0"
        self.states = 0
        self.sent = 0
        self.seen: list[float] = []  # wall times of the first and the latest state sample
        self.rounds: list[float] = []  # wall time of each round of forged samples
        self.queries: list = []
        self.subs = [observer.declare_subscriber(P.key("fr3", "state"), self._state),
                     observer.declare_subscriber(P.key("fr3", "gains"), self._gains)]
        self.token = observer.liveliness().declare_token(P.key("fr3", "alive/loop"))
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _state(self, sample) -> None:
        self.states += 1
        self.latest = P.decode("state", sample.payload.to_bytes(), {"m": 6})
        now = time.monotonic()
        self.seen = [self.seen[0] if self.seen else now, now]

    def send_control(self) -> None:
        """The supervisor's wrench, once the loop's subscriber is known; the loop, stopped
        between runs, reads it at the first tick of the next."""
        deadline = time.monotonic() + 10.0
        while not self.control.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        self.control.put(P.encode(
            "wrench", seq=1, t=0.0, sender="cli-control", wrench=[1.0, 0, 0, 0, 0, 0],
            frame="world", start=1e6, duration=1.0))
        self.control_sent = True

    def _gains(self, sample) -> None:
        self.mpc_sender = P.unpack(sample.payload.to_bytes())["sender"]

    def forged(self, seq: int) -> dict[str, bytes]:
        """One valid sample per key, each of which would change the run if it were applied."""
        state = dict(self.latest or {})
        t = state.get("t", 0.0)
        N, m = self.mpc.N, 6
        out = {
            "gains": P.encode("gains", seq=seq, t=t, sender=self.mpc_sender, t0=t,
                              dt=self.mpc.T / N, N=N, m=m, v=np.full((N, m), 50.0),
                              xi=np.full((N, m), 0.2), found=True, status="forged",
                              solver="forged", wall_s=0.0, iterations=1, cost=0.0, state_seq=0),
            "kref": P.encode("kref", seq=seq, t=t, sender="cli-forged", start=0.0,
                             schedule=self.kref),
            "wrench": P.encode("wrench", seq=seq, t=t, sender="cli-forged",
                               wrench=[40.0, 0, 0, 0, 0, 0], frame="world", start=t,
                               duration=1.0),
            "status/loop": P.encode("status", seq=seq, t=t, sender="loop-forged",
                                    service="loop", data={}),
        }
        if state:  # a solve request from the loop's sender, for a state far from the real one
            fields = {k: v for k, v in state.items() if k not in ("schema", "seq", "t")}
            fields.update(solve=True, x_err=10 * state["x_err"])
            out["state"] = P.encode("state", seq=seq, t=t, **fields)
        return out

    def _run(self) -> None:
        seq = 10**9
        commands = (("stop", {}), ("strategy", {"name": "constant"}),
                    ("config", {"set": {"decimation": 7}}))
        while not self.stop.is_set():
            seq += 1
            self.rounds.append(time.monotonic())
            for session in (self.observer, *self.strangers.values()):
                for name, payload in self.forged(seq).items():
                    session.put(P.key("fr3", name), payload)
                    self.sent += 1
            if seq % 5 == 0:
                verb, args = commands[(seq // 5) % len(commands)]
                self.queries.append(self.observer.get(
                    P.key("fr3", f"cmd/{verb}"), payload=msgpack.packb(args), timeout=0.5))
            time.sleep(0.002)

    @property
    def during_run(self) -> int:
        return sum(self.seen[0] <= t <= self.seen[-1] for t in self.rounds) if self.seen else 0

    def close(self) -> int:
        """Stop; the number of replies the queries got."""
        self.stop.set()
        self.thread.join(10)
        replies = sum(reply.ok is not None for query in self.queries for reply in query)
        self.token.undeclare()
        self.control.undeclare()
        for sub in self.subs:
            sub.undeclare()
        return replies


def _record(system: SecureSystem, out: Path) -> dict[str, np.ndarray]:
    system.cli("scenario", "run", SCENARIO, "--duration", "0.4", "--record", str(out),
               "--no-plots", "--quiet", "--timeout", "60", *system.zenoh_flags())
    with np.load(out / "trace.npz") as data:
        return {k: data[k] for k in data.files}


def _counters(system: SecureSystem) -> dict:
    time.sleep(0.6)  # a status period: the counters include the run's end
    status = system.status(wait=1.2)["status"]
    loop, mpc = status["loop"], status["mpc"]
    return {"accepted": loop["accepted"], "rejections": loop["rejections"],
            "mpc_rejections": mpc["rejections"],
            "decimation": loop["decimation"], "strategy": loop["strategy"]}


@pytest.mark.integration
def test_strangers_and_the_observer_cannot_command_the_robot(credentials, tmp_path):
    rogue = _make_credentials(tmp_path / "rogue")
    system = SecureSystem(tmp_path, "sim", credentials)
    system.up()
    try:
        clean = _record(system, tmp_path / "clean")
        after_clean = _counters(system)
        observer = system.identity_session(credentials, "observer")
        strangers = system.stranger_sessions(rogue)
        supervisor = system.identity_session(credentials, "supervisor")
        attacker = Attacker(observer, strangers, supervisor)
        attacker.send_control()
        attacker.thread.start()
        try:
            attacked = _record(system, tmp_path / "attacked")
        finally:
            replies = attacker.close()
        after_attack = _counters(system)
        joined = {name: has_peers(s) for name, s in strangers.items()}
        forged = attacker.forged(1)
        for session in (observer, supervisor, *strangers.values()):
            session.close()
    finally:
        system.down()
    print(f"\nattack: {attacker.sent} samples put ({attacker.during_run} rounds while the loop "
          f"ran), {len(attacker.queries)} queries, {replies} replies; observer read "
          f"{attacker.states} state samples; strangers joined {joined}\n"
          f"clean run {after_clean['accepted']}, attacked run "
          f"{after_attack['accepted']}; loop rejections "
          f"{after_attack['rejections']}, MPC rejections {after_attack['mpc_rejections']}")
    # every forged sample is one the receivers would have taken
    assert P.decode("gains", forged["gains"], {"m": 6})["found"]
    P.decode_kref(forged["kref"], 6, P.SequenceGuard())
    P.decode("wrench", forged["wrench"])
    P.decode("state", forged["state"], {"m": 6})
    assert attacker.during_run >= 20 and attacker.states > 100  # the observer reads state
    assert replies == 0 and not any(joined.values())
    for name in COMPARED:
        assert np.array_equal(attacked[name], clean[name]), name
    assert np.array_equal(attacked["solve_t"], clean["solve_t"])
    # each run's counts are its own (from its reset); plan counts vary from run to run, what
    # the supervisor put and every rejection are exact
    attacked_accepted, clean_accepted = after_attack["accepted"], after_clean["accepted"]
    assert attacked_accepted["kref"] == clean_accepted["kref"] == 1
    assert attacker.control_sent and attacked_accepted.get("wrench", 0) == 1  # the control
    assert clean_accepted.get("wrench", 0) == 0
    assert attacked_accepted["gains"] >= len(attacked["solve_t"])
    assert after_attack["rejections"] == after_clean["rejections"] == {}
    assert after_attack["mpc_rejections"] == after_clean["mpc_rejections"] == {}
    assert (after_attack["decimation"], after_attack["strategy"]) == (1, "mpc")
