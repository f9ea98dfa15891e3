"""The operator's page (``GET /``, service/static/) in a real browser: Debian's chromium
driven by Playwright, against ``apg rsu`` as a real process and ``apg fleet`` on
loopback. The vehicles appear and move, the advisory table is the plan's, the plan's
timeline and the game's internals fill, an over-budget planner turns the vehicles to
fallback and raises the banner, a recording replays and scrubs, and nothing is loaded
from anywhere but the RSU. Screenshots go to ``$APG_SCREENSHOTS`` (else the test's
temporary directory)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from apg.cli import main
from service.app import STATIC
from service.process import RsuProcess
from tests.net import free_port, new_rsu_id

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
APG = [sys.executable, "-m", "apg"]
VEHICLES = "#vehicles [data-vehicle]"
S_BY_ID = "els => Object.fromEntries(els.map(e => [e.dataset.vehicle, +e.dataset.s]))"
SCENE = "els => els.map(e => e.dataset.vehicle + ':' + e.dataset.s).join(' ')"
CAV_ON_FALLBACK = (
    "[...document.querySelectorAll('#vehicles [data-kind=cav]')]"
    ".some(e => e.dataset.mode === 'fallback')"
)
PAGE_FILES = {"index.html", "dashboard.js", "dashboard.css", "uPlot.esm.js"}

playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed")
if not Path(CHROMIUM).exists():
    if os.environ.get("CI") == "true":
        raise RuntimeError(f"CI=true and no chromium at {CHROMIUM}: .ci/run installs it")
    pytest.skip("no chromium on this machine (apt-get install chromium)", allow_module_level=True)


def shots(tmp_path: Path) -> Path:
    where = Path(os.environ.get("APG_SCREENSHOTS") or tmp_path)
    where.mkdir(parents=True, exist_ok=True)
    return where


@pytest.fixture
def browser() -> Iterator[Any]:
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                              args=["--no-sandbox", "--disable-gpu"])  # fmt: skip
        try:
            yield b
        finally:
            b.close()


def fleet(rsu: RsuProcess, seed: int, duration_s: float = 60.0) -> subprocess.Popen[str]:
    """``apg fleet`` against ``rsu`` (the caller ends it: :func:`ended`)."""
    return subprocess.Popen(
        [*APG, "fleet", "--rsu-id", rsu.rsu_id, "--bus", "zenoh", "--zenoh-connect",
         rsu.zenoh_endpoint, "--vehicles", "8", "--penetration", "0.5", "--seed", str(seed),
         "--duration", str(duration_s), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def ended(proc: subprocess.Popen[str] | None) -> None:
    """Stop ``proc`` if it still runs and close its pipes (a test that fails midway
    leaves no process or open pipe behind for the next one's warnings)."""
    if proc is None:
        return
    if proc.poll() is None:
        proc.kill()
    proc.communicate(timeout=30)


def open_page(browser: Any, url: str) -> tuple[Any, list[str]]:
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    requested: list[str] = []
    page.on("request", lambda r: requested.append(r.url))
    page.goto(url)
    page.wait_for_selector("body[data-ready=true]", timeout=30_000)
    return page, requested


def test_the_pages_files_load_nothing_from_elsewhere() -> None:
    """No script, style, font or image of the page names another host: the RSU often
    stands where there is no internet. uPlot is vendored with its licence."""
    outside = re.compile(
        r"""(?:src|href)\s*=\s*["']\s*(?:https?:)?//"""
        r"""|import[^;]*?from\s*["']\s*(?:https?:)?//"""
        r"""|url\(\s*["']?\s*(?:https?:)?//"""
    )
    files = [p for p in STATIC.rglob("*") if p.suffix in (".html", ".js", ".css")]
    assert {p.name for p in files} >= {
        "index.html",
        "dashboard.js",
        "dashboard.css",
        "uPlot.esm.js",
    }
    for p in files:
        assert not outside.search(p.read_text()), p
    assert "MIT" in (STATIC / "vendor" / "uplot" / "LICENSE").read_text()


def test_the_page_shows_the_fleet_live(browser: Any, tmp_path: Path) -> None:
    rec = tmp_path / "run.jsonl"
    rsu = RsuProcess(new_rsu_id(), http_port=free_port(), zenoh_port=free_port(),
                     extra=["--record", str(rec)])  # fmt: skip
    rsu.start()
    cars = None
    try:
        rsu.wait_ready()
        cars = fleet(rsu, seed=1)
        page, requested = open_page(browser, rsu.url + "/")
        # the vehicles appear, coloured by kind, and move
        page.wait_for_function("document.querySelectorAll('#vehicles [data-vehicle]').length >= 4",
                               timeout=30_000)  # fmt: skip
        kinds = page.eval_on_selector_all(VEHICLES, "els => els.map(e => e.dataset.kind)")
        assert set(kinds) <= {"cav", "chdv", "hdv"} and "cav" in kinds
        first = page.eval_on_selector_all(VEHICLES, S_BY_ID)
        moved: list[str] = []
        deadline = time.monotonic() + 15.0  # some may stand at a stop line a while
        while len(moved) < 2 and time.monotonic() < deadline:
            page.wait_for_timeout(500)
            later = page.eval_on_selector_all(VEHICLES, S_BY_ID)
            moved = [v for v in first if v in later and later[v] > first[v] + 1.0]
        assert len(moved) >= 2, (first, later)
        # the advisory table is the plan the page names, advisory for advisory
        page.wait_for_function("document.querySelectorAll('#advisories tbody tr').length >= 1")
        meta, rows = page.evaluate("""() => [document.getElementById('plan-meta').textContent,
            [...document.querySelectorAll('#advisories tbody tr')].map(
                tr => [...tr.children].map(td => td.textContent))]""")  # one frame: both at once
        tick = int(re.search(r"tick (\d+)", meta).group(1))  # type: ignore[union-attr]
        history = httpx.get(rsu.url + "/v1/plan/history", timeout=10).json()
        (plan,) = [p for p in history if p["tick"] == tick]
        want = {a["vehicle_id"]: a for a in plan["advisories"]}
        assert {r[0] for r in rows} == set(want)
        for vid, _, mode, accel, target, *_ in rows:
            assert mode == want[vid]["mode"]
            assert float(accel) == pytest.approx(want[vid]["acceleration"], abs=0.006)
            assert float(target) == pytest.approx(want[vid]["target_speed"], abs=0.006)
        # the game's internals: phi for every vehicle of the plan, alpha and beta for humans
        game = page.eval_on_selector_all(
            "#game tbody tr", "trs => trs.map(tr => [...tr.children].map(td => td.textContent))"
        )
        assert {g[0] for g in game} >= set(plan["phi"])
        # the plan's timeline: bars of conflict zones for the advised vehicles
        page.wait_for_function("document.querySelectorAll('#gantt rect[data-zone]').length >= 1",
                               timeout=15_000)  # fmt: skip
        # health: a status, the figures, three charts
        assert page.inner_text("#status") in ("ok", "degraded")
        assert page.locator("#charts canvas").count() >= 3
        assert "tick" in page.inner_text("#health")
        page.screenshot(path=str(shots(tmp_path) / "dashboard-live.png"), full_page=True)
        _, err = cars.communicate(timeout=90)
        assert cars.returncode == 0, err[-2000:]
    finally:
        ended(cars)
        rsu.close()
    origin = rsu.url
    assert requested and all(u.startswith(origin) for u in requested), [
        u for u in requested if not u.startswith(origin)
    ]
    # the RSU recorded the run: the page replays it and scrubs through it
    header, *frames = [json.loads(line) for line in rec.read_text().splitlines()]
    assert header["format"] == "apg-recording/1" and len(frames) > 50
    assert any(f["plan"]["advisories"] for f in frames)
    page.set_input_files("#replay-file", str(rec))
    page.wait_for_selector("#replay:not([hidden])")
    scrub = page.locator("#replay-scrub")
    last = int(scrub.get_attribute("max") or 0)
    assert last == len(frames) - 1
    seen = []
    for k in (0, last // 3, 2 * last // 3):
        scrub.evaluate(f"(el) => {{ el.value = {k}; el.dispatchEvent(new Event('input')); }}")
        seen.append(page.eval_on_selector_all(VEHICLES, SCENE))
        assert f"frame {k + 1}/{len(frames)}" in page.inner_text("#clock")
    assert len(set(seen)) == 3  # three moments, three scenes
    page.screenshot(path=str(shots(tmp_path) / "dashboard-replay.png"), full_page=True)
    # a case of the experiments, recorded by apg experiment replay, replays the same way
    sim = tmp_path / "case.jsonl"
    assert main(["experiment", "replay", "--seed", "3", "--penetration", "0.5", "--out",
                 str(tmp_path / "case"), "--recording", str(sim)]) == 0  # fmt: skip
    page.set_input_files("#replay-file", str(sim))
    page.wait_for_function("document.getElementById('rsu-id').textContent.startsWith('case 3')")
    n = len(sim.read_text().splitlines()) - 1
    scrub.evaluate(f"(el) => {{ el.value = {n // 2}; el.dispatchEvent(new Event('input')); }}")
    assert f"frame {n // 2 + 1}/{n}" in page.inner_text("#clock")
    assert page.locator(VEHICLES).count() >= 1


def test_an_over_budget_planner_turns_the_vehicles_to_fallback_and_raises_the_banner(
    browser: Any, tmp_path: Path
) -> None:
    """A solve budget of half a millisecond: no plan ever comes back in time, so every
    tick is an overrun and every CAV is on the fallback; the page says so."""
    rsu = RsuProcess(new_rsu_id(), http_port=free_port(), zenoh_port=free_port(),
                     extra=["--tick-solve-budget-ms", "0.5"])  # fmt: skip
    rsu.start()
    cars = None
    try:
        rsu.wait_ready()
        cars = fleet(rsu, seed=2, duration_s=20.0)
        page, _ = open_page(browser, rsu.url + "/")
        page.wait_for_function(
            CAV_ON_FALLBACK,
            timeout=30_000,
        )
        page.wait_for_selector("#banner:not([hidden])", timeout=10_000)
        banner = page.inner_text("#banner")
        assert "fallback" in banner.lower() or "overrun" in banner.lower(), banner
        # the advisories table says so too (waited for: the table re-renders each
        # message, so an instant's count can fall between two renders under load)
        page.wait_for_selector("#advisories tbody td.mode-fallback", timeout=10_000)
        assert page.inner_text("#status") == "degraded"
        page.screenshot(path=str(shots(tmp_path) / "dashboard-fallback.png"), full_page=True)
    finally:
        ended(cars)
        rsu.close()


def test_the_page_asks_for_a_token_where_the_rsu_wants_one(browser: Any, tmp_path: Path) -> None:
    """An RSU with tokens: the page without one says what to do; with ?token= it works."""
    from service.auth import new_token

    reader = new_token("operator", ["read"])
    (tmp_path / "tokens.json").write_text(json.dumps({"tokens": [reader["entry"]]}))
    rsu = RsuProcess(new_rsu_id(), http_port=free_port(), zenoh_port=free_port(),
                     token=reader["token"],
                     extra=["--http-tokens-file", str(tmp_path / "tokens.json")])  # fmt: skip
    rsu.start()
    try:
        rsu.wait_ready()
        page = browser.new_page()
        page.goto(rsu.url + "/")
        page.wait_for_selector("#banner:not([hidden])", timeout=15_000)
        assert "token" in page.inner_text("#banner")
        page.goto(rsu.url + "/?token=" + reader["token"])
        page.wait_for_selector("body[data-ready=true]", timeout=15_000)
        deadline = time.monotonic() + 10
        while page.inner_text("#status") not in ("ok", "degraded") and time.monotonic() < deadline:
            page.wait_for_timeout(200)
        assert page.inner_text("#status") in ("ok", "degraded")
    finally:
        rsu.close()
