"""The `apg` command: the benchmark's JSON document has the documented shape."""

from __future__ import annotations

import json
import pathlib

import pytest

from apg.cli import main
from tests.net import redis_url as redis_url  # the fixture


def test_bench_solver_json_document(
    capsys: pytest.CaptureFixture[str], tmp_path: pathlib.Path
) -> None:
    png = tmp_path / "bench.png"
    argv = ["bench", "solver", "--vehicles", "4", "--trials", "2", "--closed-loop-cases", "1"]
    assert main([*argv, "--json", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(capsys.readouterr().out)
    (case,) = doc["cases"]
    assert case["vehicles"] == 4 and case["horizon"] == 8 and case["trials"] == 2
    for side in ("ours", "slsqp"):
        assert set(case[side]) == {"median_ms", "p90_ms", "p99_ms", "objective", "max_violation"}
        assert case[side]["median_ms"] <= case[side]["p90_ms"] <= case[side]["p99_ms"]
    assert case["speedup"] > 0 and "objective_gap" in case
    # the solve in evaluations of the compiled objective, timed in the same run
    assert 0 < case["eval_ms"] < case["ours"]["median_ms"]
    assert case["solve_in_evals"] == pytest.approx(case["ours"]["median_ms"] / case["eval_ms"])
    cl = doc["closed_loop"]
    assert cl["cases"] == 1 and cl["cleared_all"] == 1 and cl["zone_conflicts"] == 0
    assert cl["median_tick_ms"] > 0


def test_continuous_ticks_come_from_the_middle_of_a_flow_with_the_sizes_count() -> None:
    """The continuous mode's ticks: from 30 s on of a Poisson-flow run, each problem
    holding exactly the asked count of vehicles, with an interacting pair, and the
    starts a tick races; each is timed as a fresh one is."""
    from bench.solver import WARM_UP_S, _time_ours, continuous_ticks
    from solver.apg import PlannerConfig
    from solver.geometry import default_map

    config = PlannerConfig()
    ticks = continuous_ticks(default_map(), 8, 2, 0, config, max_runs=1)  # stops at 2
    assert len(ticks) == 2
    for tk in ticks:
        assert tk.problem.n_vehicles == 8 and tk.problem.n_zone_rows > 0
        assert "free_flow" in tk.starts
    ms, _, viol = _time_ours(ticks, config)
    assert all(m > 0 for m in ms) and max(viol) < 0.05
    assert WARM_UP_S == 30.0


def test_bench_solver_table_and_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(["bench", "solver", "--vehicles", "4", "--trials", "1", "--closed-loop-cases", "0"])
        == 0
    )
    assert "| vehicles |" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["bench", "solver", "--vehicles", "four"])
    assert main(["bench", "solver", "--trials", "0"]) == 2


def test_bench_tick_drives_a_real_rsu_process(capsys: pytest.CaptureFixture[str]) -> None:
    """A short run: an `apg rsu` child on loopback, three virtual CAVs over Zenoh, and a
    two-step ingestion ramp, with the RSU re-planning on events and then periodically."""
    from bench.tick import bench_tick, format_table

    doc = bench_tick([3], 3.0, ingest_rates=(500, 1000), ingest_seconds=1.0)
    run, periodic = doc["runs"]
    assert (run["replan"], periodic["replan"]) == ("event", "periodic")
    assert run["vehicles"] == 3 and run["states_sent"] >= 60 and run["advisories"] >= 30
    # every advisory names the state it was planned from: latency is measured on them
    assert 0 < run["latency_ms"]["median"] <= run["latency_ms"]["p99"]
    assert 0 < run["tick_to_advisory_ms"]["median"] < run["latency_ms"]["p99"]
    assert run["ticks"] >= 20 and run["solve_ms"]["median"] > 0
    # on events the RSU plans more often than its 10 Hz floor: three vehicles at 10 Hz
    assert run["ticks"] > periodic["ticks"] and "ingestion" not in periodic
    assert run["states_lost"] == 0 and set(run["stages_ms"]) >= {"wait", "solve", "publish"}
    steps = run["ingestion"]["steps"]
    assert steps[0]["offered"] == 500 and steps[0]["accepted"] > 0
    table = format_table(doc)
    assert "| vehicles |" in table and "Ingestion" in table and "periodic / event" in table
    assert main(["bench", "tick", "--seconds", "0"]) == 2
    with pytest.raises(SystemExit):
        main(["bench", "tick", "--replan", "sometimes"])


def test_bench_planners_times_every_tick_of_each_methods_runs(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    png = tmp_path / "planners.png"
    argv = ["bench", "planners", "--vehicles", "4", "--rates", "1.0", "--cases", "1",
            "--methods", "apg,fcfs", "--json", "--plot", str(png)]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    rows = {r["method"]: r for r in doc["rows"]}
    assert set(rows) == {"apg", "fcfs"} and doc["cases"] == 1
    for r in rows.values():
        assert r["vehicles"] == 4 and r["ticks"] > 10  # one tick per 0.1 s of the run
        assert 0 < r["median_ms"] <= r["p90_ms"] <= r["p99_ms"] <= r["max_ms"]
        assert 0.0 <= r["over_period"] <= 1.0 and "ms" not in r
    assert rows["apg"]["median_vs_apg"] == pytest.approx(1.0)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["bench", "planners", "--methods", "apg,nope"]) == 2


def test_bench_fuzz_survives_and_accounts_for_every_message(
    redis_url: str, tmp_path: pathlib.Path
) -> None:
    """A short run: 2,000 hostile messages of every kind over Zenoh, Redis and HTTP
    while four CAVs drive. The RSU lives and exits 0, every message that reached it is
    accepted, rejected by reason or dropped (none vanishes), no HTTP request is a 5xx,
    and the vehicles clear without a collision, as they did alone."""
    from bench.fuzz import bench_fuzz, format_table, plot_doc

    # the hostile process at the normal priority: among the suite's workers a niced one
    # barely ran, and the fleet drove case after case while it waited (116 s)
    doc = bench_fuzz(2000, vehicles=4, cases=1, rate_hz=800.0, redis_url=redis_url, case_s=40.0,
                     again_pass=False, hostile_nice=0)  # fmt: skip
    assert doc["rsu_alive"] and doc["exit_code"] == 0, doc["log_tail"]
    assert doc["offered"] == 2000 and doc["accounted"] == doc["reached"]
    assert not [c for c in doc["http_codes"] if c.startswith("5") or not c.isdigit()]
    expected = {"malformed_json", "invalid", "oversized", "unsupported_version",
                "implausible", "wrong_sender", "stale_seq", "rate_limited"}  # fmt: skip
    assert expected <= set(doc["rejects"]), doc["rejects"]
    (alone,), attacked = doc["baseline"], doc["attacked"]
    assert alone["collisions"] == 0 and all(c["collisions"] == 0 for c in attacked)
    assert attacked[0]["cleared"] == alone["cleared"] == 4
    assert doc["rss_peak_mb"] > 0 and "| reject reason |" in format_table(doc)
    plot_doc(doc, str(tmp_path / "fuzz.png"))
    assert (tmp_path / "fuzz.png").stat().st_size > 10_000


def test_bench_soak_samples_a_real_rsu_process(tmp_path: pathlib.Path) -> None:
    """A soak of 30 s sampled every 5 s: the fleet's cases one after another
    (each case's vehicles dropped by the RSU at once when its session closes), the
    operator's polls and WebSocket sessions succeed, hostile messages are rejected, and
    every sample has its figures."""
    from bench.soak import bench_soak, format_table, memory_slope, plot_doc

    doc = bench_soak(0.5, vehicles=4, hostile_hz=20.0, sample_s=5.0, redis_url=None)
    assert doc["rsu_alive"] and doc["exit_code"] == 0
    rows = doc["rows"]
    # the last case may end a few seconds early (no case starts in the last 5 s), and a
    # partial last sample is left out
    assert 5 <= len(rows) <= 6 and [r["minute"] for r in rows] == pytest.approx(
        [k * 5 / 60 for k in range(1, len(rows) + 1)]
    )
    for r in rows:
        assert r["rsu_mb"] > 50 and r["worker_mb"] > 50 and r["fds"] > 0 and r["threads"] > 1
        assert r["ticks"] > 30 and r["states_sent"] > 50 and 0.0 <= r["steal_share"] <= 1.0
        assert 0.0 <= r["others_share"] <= 1.0 - r["steal_share"]
    assert all("overran" in line for line in doc["overrun_log"])
    assert doc["advisories"] > 300 and doc["rejected"] > 100
    assert doc["cases"] >= 1 and doc["vehicles_driven"] >= 4 and doc["collisions"] == 0
    assert sum(r["gone"] for r in rows) >= 1
    op = doc["operator"]
    assert op["http_ok"] >= 4 * 20 and op["http_other"] == op["http_error"] == 0
    assert op["ws_sessions"] >= 2 and op["ws_messages"] > 20 and op["ws_error"] == 0
    assert "| minute |" in format_table(doc)
    plot_doc(doc, str(tmp_path / "soak.png"))
    assert (tmp_path / "soak.png").stat().st_size > 10_000
    # the slope: exact on a line, its interval around it on noise
    assert memory_slope([1, 2, 3, 4], [10, 11, 12, 13])["mb_per_h"] == pytest.approx(60.0)
    noisy = memory_slope(list(range(50)), [100 + 0.01 * k + (-1) ** k for k in range(50)])
    assert noisy["lo"] < 0.6 < noisy["hi"]
    assert main(["bench", "soak", "--minutes", "0"]) == 2


def test_bench_signing_times_sign_and_verify_against_decoding(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["bench", "signing", "--rounds", "3", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [m["message"] for m in doc["messages"]] == ["state", "advisory"]
    for m in doc["messages"]:
        assert m["signed_bytes"] > m["bytes"] > 100
        for part in ("decode", "sign", "verify_and_decode"):
            assert 0 < m[part]["median_us"] <= m[part]["p99_us"]
        assert m["verify_ratio"] > 1  # checking a signature costs more than the decode alone
    assert main(["bench", "signing", "--rounds", "0"]) == 2


def test_a_soaks_collision_is_kept_with_the_last_seconds_of_both_vehicles() -> None:
    """A fleet with ``record`` keeps each step (where each vehicle was, and what it was
    told); the soak's record of a collision is the case, the pair and their last 3 s.
    Two seconds of a case with no RSU on the in-memory hub: every CAV on its own."""
    import asyncio

    from bench.soak import collision_record
    from clients.fleet import Fleet
    from clients.scenario import sample_scenario
    from service.bus.memory import MemoryHub, MemoryLink
    from solver.geometry import default_map

    imap = default_map()
    sc = sample_scenario(imap, 3, 4, penetration=1.0)
    link = MemoryLink(MemoryHub(), "nobody")
    fleet = Fleet(imap, sc, link, duration_s=2.0, record=True)

    async def drive() -> None:
        await link.start()
        await fleet.run()
        await link.close()

    asyncio.run(drive())
    assert len(fleet.trace) == 20 and fleet.trace[-1]["told"] == [None] * 4
    assert fleet.trace[-1]["s"][0] > fleet.trace[0]["s"][0]  # it drove
    rec = collision_record(imap, fleet, 3, 0, 1, t=fleet.trace[-1]["t"], seconds=1.0)
    assert rec["case_seed"] == 3 and [v["vehicle_id"] for v in rec["pair"]] == ["v0", "v1"]
    a = rec["pair"][0]
    assert a["route"] == imap.paths[sc.vehicles[0].path_index].route_id and a["kind"] == "cav"
    assert len(a["steps"]) == 11 and a["steps"][-1][1] == fleet.trace[-1]["s"][0]
    assert "Collision in case seed 3" in format_soak({"collision_cases": [rec]})


def format_soak(extra: dict[str, object]) -> str:
    """The soak's table of a document with no minutes, and ``extra``."""
    from bench.soak import format_table

    doc = {"minutes": 0, "vehicles": 4, "cases": 1, "cleared": 4, "vehicles_driven": 4,
           "collisions": 1, "states_sent": 0, "advisories": 0, "fallback_advisories": 0,
           "hostile_hz": 0, "rejected": 0, "operator": {}, "rsu_alive": True, "exit_code": 0,
           "overruns": 0, "late_ticks": 0, "ticks": 0, "rss_first_mb": 0, "rss_peak_mb": 0,
           "rss_last_mb": 0, "memory_slope": {"mb_per_h": 0, "lo": 0, "hi": 0}, "fds": (0, 0),
           "threads": (0, 0), "p99_first_quarter_ms": 0, "p99_last_quarter_ms": 0,
           "rows": [], **extra}  # fmt: skip
    return format_table(doc)
