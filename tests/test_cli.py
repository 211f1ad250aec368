"""The vicmpc command line, run as a real subprocess."""

import json
import subprocess
import sys
import time

import numpy as np

from vicmpc.common.trace import REQUIRED

from .support.problems import scenario_a_problem


def _vicmpc(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "vicmpc.services.supervisor.cli", *args],
                          capture_output=True, text=True, cwd=cwd, timeout=600)


def test_solve_prints_the_plan_as_json(tmp_path):
    path = tmp_path / "problem.json"
    path.write_text(json.dumps(scenario_a_problem().to_dict()))
    done = _vicmpc("solve", str(path), "--solver", "reference")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["found"] and out["status"] == "Solve_Succeeded"
    assert np.array(out["v"]).shape == (100, 1) and np.array(out["K"]).shape == (100, 1, 1)
    assert np.allclose(np.array(out["K"])[:, 0, 0], 10.0 * np.array(out["v"])[:, 0])


def test_solve_refuses_a_bad_problem(tmp_path):
    data = scenario_a_problem().to_dict()
    data["Lambda"] = [[-1.0]]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    done = _vicmpc("solve", str(path))
    assert done.returncode == 2
    assert "Lambda is not positive definite" in done.stderr


def test_sim_writes_trace_metrics_and_figures(tmp_path):
    out = tmp_path / "run"
    done = _vicmpc("sim", "paper-fr3-contact", "--strategy", "mpc", "--duration", "0.3",
                   "--out", str(out), "--quiet")
    assert done.returncode == 0, done.stderr
    with np.load(out / "trace.npz") as trace:
        assert set(REQUIRED) <= set(trace.files)
        assert trace["K_d"].shape[1:] == (6, 6) and trace["tau"].shape[1] == 7
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scenario"] == "paper-fr3-contact" and metrics["info"]["friction"] is True
    for name in ("error.png", "stiffness.png", "eigenvalues.png", "torques.png"):
        assert (out / name).stat().st_size > 1000
    again = _vicmpc("plot", str(out))
    assert again.returncode == 0 and "error.png" in again.stdout


def test_sim_rejects_unknown_scenario(tmp_path):
    done = _vicmpc("sim", "paper-5", "--out", str(tmp_path))
    assert done.returncode != 0 and "invalid choice" in done.stderr


def test_invalid_live_input_is_refused_before_anything_is_sent():
    done = _vicmpc("kref", "set", "--diag", "600", "-5", "600", "80", "80", "80",
                   "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 2 and "positive definite" in done.stderr
    done = _vicmpc("kref", "set", "--diag", "600", "600", "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 2 and "shape" in done.stderr
    done = _vicmpc("force", "apply", "--wrench", "1", "2", "3", "--duration", "1",
                   "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 2 and "6 numbers" in done.stderr
    done = _vicmpc("force", "apply", "--wrench", "nan", "0", "0", "0", "0", "0",
                   "--duration", "1", "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 2 and "non-finite" in done.stderr


def test_status_with_nothing_running_says_so():
    done = _vicmpc("status", "--json", "--wait", "0.3", "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 0
    assert json.loads(done.stdout)["alive"] == {"loop": False, "mpc": False,
                                                "supervisor": False}


def test_up_refuses_unknown_services():
    done = _vicmpc("up", "--services", "loop,optimiser")
    assert done.returncode == 2
    assert "subset of loop,mpc,supervisor" in done.stderr and "Traceback" not in done.stderr


def test_fleet_with_nothing_running_says_so():
    done = _vicmpc("fleet", "--json", "--wait", "0.3", "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 0 and json.loads(done.stdout) == {"robots": {}}
    done = _vicmpc("fleet", "--wait", "0.3", "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 0 and "no vicmpc service heard" in done.stdout


def test_down_with_nothing_started_for_a_robot(tmp_path):
    done = _vicmpc("down", "--robot", "a", cwd=tmp_path)
    assert done.returncode == 0 and "nothing to stop" in done.stderr
    assert not (tmp_path / "runs").exists()


def test_a_client_without_its_router_gets_a_clear_error():
    done = _vicmpc("fleet", "--mode", "client", "--connect", "tcp/127.0.0.1:1")
    assert done.returncode == 2 and "router not reachable" in done.stderr
    assert "Traceback" not in done.stderr


def test_a_killed_service_s_zombie_is_not_running():
    """``up`` starts a killed service again before its new parent has reaped it."""
    from vicmpc.services.supervisor.lifecycle import _alive

    child = subprocess.Popen(["sleep", "30"])
    try:
        assert _alive(child.pid)
        child.kill()
        deadline = time.monotonic() + 10.0
        while _alive(child.pid) and time.monotonic() < deadline:  # a zombie until wait()
            time.sleep(0.01)
        assert not _alive(child.pid) and child.poll() is not None
    finally:
        child.kill()
        child.wait()


def test_up_hands_the_loop_only_the_timing_flags_it_was_given():
    from vicmpc.services.loop.arguments import parser as loop_parser
    from vicmpc.services.supervisor.cli import parser
    from vicmpc.services.supervisor.lifecycle import _service_commands

    given = ["--spin", "0.0003", "--warm-caches", "off", "--rt-priority", "70"]
    loop = _service_commands(parser().parse_args(["up", *given]))["loop"]
    module = loop.index("vicmpc.services.loop.main")
    args = loop_parser().parse_args(loop[module + 1:])  # the loop itself accepts them
    assert (args.spin, args.warm_caches, args.rt_priority) == (0.0003, "off", 70)
    plain = _service_commands(parser().parse_args(["up"]))["loop"]
    assert not {"--spin", "--warm-caches", "--rt-priority"} & set(plain)  # the loop's defaults
