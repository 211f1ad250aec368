"""``vicmpc soak`` (services/supervisor/soak.py): a short soak of the realtime system as three
processes, and its checks of what it is given."""

import json
import subprocess
import sys

import numpy as np
import pytest

from vicmpc.common.schedule_validation import validate
from vicmpc.common.schedules import evaluate
from vicmpc.services.supervisor.soak import (
    _growth,
    _rss_span,
    random_push,
    random_schedule,
)

from .support.system import ended, free_port

CLI = [sys.executable, "-m", "vicmpc.services.supervisor.cli"]


@pytest.mark.integration
def test_a_short_soak_reports_rss_misses_holds_and_rejections(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "soak.json"
    done = subprocess.run([*CLI, "soak", "--minutes", "0.5", "--every", "1", "--seed", "7",
                           "--json", str(out), "--run-dir", str(tmp_path / "run"),
                           "--listen", endpoint, "--connect", endpoint],
                          capture_output=True, text=True, timeout=240)
    report = json.loads(out.read_text())
    print(f"\nsoak 0.5 min: rc {done.returncode}, load {report['load']}, growth "
          f"{report['rss_growth']}, holds {report['holds']} ({report['hold_s']:.2f} s), "
          f"misses {report['loop']['misses']} of {report['loop']['ticks']}, sent "
          f"{report['sent']}, rejections {report['loop']['rejections']} / "
          f"{report['mpc']['rejections']}, faults {report['faults']}")
    assert json.loads(done.stdout) == report
    assert set(report["rss_kb"]) == set(report["rss"]) == {"loop", "mpc", "supervisor"}
    assert all(span["growth"] == report["rss_growth"][name]
               for name, span in report["rss"].items())
    for samples in report["rss_kb"].values():
        assert len(samples) >= 20 and all(kb and kb > 1000 for _, kb in samples)
    assert report["sent"]["kref"] + report["sent"]["wrench"] >= 20
    assert report["loop"]["accepted"]["kref"] >= report["sent"]["kref"]  # all valid, all taken
    assert report["loop"]["accepted"]["wrench"] >= report["sent"]["wrench"]
    assert report["loop"]["ticks"] > 20_000 and report["state_samples"] > 10_000
    assert report["ok"] == (not report["faults"] and max(report["rss_growth"].values()) < 0.05)
    assert done.returncode == (0 if report["ok"] else 1), done.stderr[-3000:]
    assert report["ok"], (report["faults"], report["rss_growth"])
    assert not (tmp_path / "run" / "pids.json").exists()  # taken down
    assert all(ended(pid) for pid in report["pids"].values())



def test_random_inputs_are_valid_and_vary():
    rng = np.random.default_rng(3)
    K0 = np.array([600.0, 600.0, 600.0, 80.0, 80.0, 80.0])
    schedules = [random_schedule(rng, K0) for _ in range(20)]
    for schedule in schedules:
        validate(schedule, 0.0, 600.0)
        assert np.all(np.diag(evaluate(schedule, 1.0)) < 1.7 * K0)
    assert {s.kind for s in schedules} == {"constant", "sinusoid"}
    pushes = [random_push(rng) for _ in range(20)]
    forces = [np.linalg.norm(w[:3]) for w, _ in pushes]
    assert all(2.0 <= f <= 15.0 + 1e-9 for f in forces) and np.ptp(forces) > 3.0
    assert all(0.2 <= d <= 3.0 for _, d in pushes)


def test_rss_growth_is_measured_from_the_end_of_the_warm_up():
    samples = [(0.0, 100), (10.0, 200), (19.9, 210), (30.0, 230), (59.0, 220.5)]
    assert _growth(samples, minutes=1.0) == pytest.approx(220.5 / 210 - 1.0)  # 20 s at least
    samples = [(0.0, 100), (20.0, 150), (59.0, 200), (200.0, 210)]
    assert _growth(samples, minutes=4.0) == pytest.approx(210 / 200 - 1.0)  # a quarter
    assert _growth([(0.0, None)], minutes=1.0) is None
    assert _rss_span(samples, minutes=4.0) == {"baseline_kb": 200, "end_kb": 210,
                                                "growth": pytest.approx(210 / 200 - 1.0)}


@pytest.mark.parametrize("flags, message", [
    (["--minutes", "nan"], "--minutes must be a finite number > 0"),
    (["--minutes", "0"], "--minutes must be a finite number > 0"),
    (["--minutes", "1", "--every", "-1"], "--every must be a finite number > 0"),
    (["--minutes", "1", "--json", "/nonexistent/dir/x.json"], "its directory does not exist"),
])
def test_bad_flags_are_refused_before_anything_starts(flags, message, tmp_path):
    done = subprocess.run([*CLI, "soak", *flags, "--run-dir", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "run").exists()
