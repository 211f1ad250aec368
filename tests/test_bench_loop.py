"""``vicmpc bench loop`` (services/supervisor/bench_loop.py): the report's layout and sense."""

from vicmpc.services.supervisor.bench_loop import PARTS, run_bench


def test_report_has_every_part_and_the_tick_per_strategy_and_the_floor():
    report = run_bench(quick=True, ticks=120, sim_scenarios=())
    names = {(r["name"], r["strategy"]) for r in report["rows"]}
    for strategy in ("naive", "mpc"):
        assert {(part, strategy) for part in (*PARTS, "tick")} <= names
    for row in report["rows"]:
        assert set(row) >= {"name", "strategy", "p50_us", "p99_us", "p999_us", "max_us"}
        assert 0 < row["p50_us"] <= row["p99_us"] <= row["p999_us"] <= row["max_us"]
    floor = report["floor"]
    assert 0 < floor["p50_us"] <= floor["p99_us"]
    ticks = [r for r in report["rows"] if r["name"] == "tick"]
    assert all(r["ratio_to_floor_p50"] == r["p50_us"] / floor["p50_us"] for r in ticks)
    assert report["sim"] == []
    pace = report["paced"]
    assert pace["period_s"] == 1e-3 and pace["ticks"] == 60
    assert {(r["strategy"], r["warm_caches"]) for r in pace["rows"]} == {
        (strategy, warm) for strategy in ("naive", "mpc") for warm in (False, True)}
    for row in (*pace["rows"], pace["floor"]):
        assert 0 < row["p50_us"] <= row["p99_us"]
