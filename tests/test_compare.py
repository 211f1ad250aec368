"""``vicmpc compare``: every strategy on the same scenario writes its trace and the three
reports; report.json's rows carry every key; bad input is a clear error."""

import json

import numpy as np
import pytest

from vicmpc.services.supervisor.cli import main
from vicmpc.services.supervisor.compare import KEYS


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    code = main(["compare", "paper-1dof", "stiffen-while-pushed", "--strategies",
                 "naive,tank,mpc", "--duration", "0.3", "--out", str(out)])
    return code, out


def test_writes_every_file(compared, capsys):
    code, out = compared
    assert code == 0
    for scenario in ("paper-1dof", "stiffen-while-pushed"):
        for strategy in ("naive", "tank", "mpc"):
            with np.load(out / scenario / strategy / "trace.npz") as trace:
                assert len(trace["t"]) == 301 and "stiffness_energy_injected" in trace.files
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 2 and "src='http" not in html
    assert "| tank |" in (out / "report.md").read_text()


def test_report_rows_have_the_keys(compared):
    report = json.loads((compared[1] / "report.json").read_text())
    rows = report["rows"]
    assert [(r["scenario"], r["strategy"]) for r in rows] == [
        (s, k) for s in ("paper-1dof", "stiffen-while-pushed") for k in ("naive", "tank", "mpc")]
    for row in rows:
        assert set(row) == set(KEYS)
        assert (row["tank_energy_left"] is None) == (row["strategy"] != "tank")
        assert (row["solve_p50_ms"] is None) == (row["strategy"] != "mpc")
        assert row["energy_injected_by_stiffness_variation"] >= 0.0
    assert set(report["keys"]) == set(KEYS)


def test_progress_bar_on_stderr(tmp_path, capsys):
    assert main(["compare", "paper-1dof", "--strategies", "constant", "--duration", "0.01",
                 "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert "100.0 %" in captured.err and "paper-1dof/constant" in captured.err
    assert json.loads(captured.out)["runs"] == 1


@pytest.mark.parametrize("argv, message", [
    (["compare", "paper-1dof", "--strategies", "naive,bogus"], "unknown strategies ['bogus']"),
    (["compare", "nowhere"], "invalid choice: 'nowhere'"),
    (["compare", "paper-1dof", "--duration", "nan"], "--duration must be a finite number"),
])
def test_bad_input_is_a_clear_error(tmp_path, capsys, argv, message):
    try:
        code = main([*argv, "--out", str(tmp_path / "x")])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2 and message in capsys.readouterr().err
