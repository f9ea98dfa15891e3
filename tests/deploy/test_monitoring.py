"""deploy/prometheus (alert rules, their unit tests, a scrape config) and
deploy/grafana (the dashboard): promtool checks and tests the rules, every query of
both parses as PromQL, and every metric they name is one the RSU exports."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from service.metrics import Metrics
from service.worker import PlannerStatus

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
PROM = DEPLOY / "prometheus"
GRAFANA = DEPLOY / "grafana" / "apg-rsu.json"
PROMTOOL = shutil.which("promtool")

needs_promtool = pytest.mark.skipif(
    PROMTOOL is None and os.environ.get("CI") != "true",
    reason="no promtool (Debian's prometheus package; .ci/run installs it)",
)


def promtool(*args: str, cwd: Path = PROM) -> subprocess.CompletedProcess[str]:
    assert PROMTOOL is not None, "CI=true and no promtool: .ci/run installs prometheus"
    return subprocess.run([PROMTOOL, *args], cwd=cwd, capture_output=True, text=True, timeout=60)


def exported() -> set[str]:
    """Every series name the RSU's /metrics can carry (histograms with their parts)."""
    m = Metrics()
    m.attach_planner(PlannerStatus)  # an RSU always has one: its figures appear with it
    text = m.render().decode()
    names = set()
    for name, kind in re.findall(r"^# TYPE (apg_\w+) (\w+)", text, re.M):
        names.add(name)
        if kind == "histogram":
            names |= {f"{name}_bucket", f"{name}_sum", f"{name}_count"}
    return names


def grafana_queries() -> list[str]:
    doc = json.loads(GRAFANA.read_text())
    return [t["expr"] for p in doc["panels"] for t in p["targets"]]


def alert_rules() -> list[dict[str, object]]:
    doc = yaml.safe_load((PROM / "alerts.yml").read_text())
    return [r for g in doc["groups"] for r in g["rules"]]


@needs_promtool
def test_promtool_checks_the_rules_and_their_unit_tests_pass() -> None:
    check = promtool("check", "rules", "alerts.yml")
    assert check.returncode == 0, check.stdout + check.stderr
    assert "SUCCESS: 8 rules found" in check.stdout
    test = promtool("test", "rules", "alerts_test.yml")
    assert test.returncode == 0, test.stdout + test.stderr
    config = promtool("check", "config", "prometheus.yml")
    assert config.returncode == 0, config.stdout + config.stderr


@needs_promtool
def test_every_dashboard_query_parses_as_promql(tmp_path: Path) -> None:
    """Grafana's queries, with its $instance variable as a regex, as recording rules:
    promtool parses each (a typo in a panel fails here, not on an operator's screen)."""
    rules = [{"record": f"apg:panel_{k}", "expr": q.replace("$instance", ".*")}
             for k, q in enumerate(grafana_queries())]  # fmt: skip
    group = {"name": "panels", "rules": rules}
    (tmp_path / "panels.yml").write_text(yaml.safe_dump({"groups": [group]}))
    check = promtool("check", "rules", "panels.yml", cwd=tmp_path)
    assert check.returncode == 0, check.stdout + check.stderr
    assert f"SUCCESS: {len(rules)} rules found" in check.stdout


def test_the_rules_and_the_dashboard_name_only_metrics_the_rsu_exports() -> None:
    have = exported()
    assert {"apg_ticks_total", "apg_stale_vehicles", "apg_solve_ms_bucket"} <= have
    queries = grafana_queries() + [str(r["expr"]) for r in alert_rules()]
    named = {n for q in queries for n in re.findall(r"\bapg_[a-z_]+\b", q)}
    assert named and named <= have, sorted(named - have)
    assert len(grafana_queries()) >= 20
    alerts = {r["alert"] for r in alert_rules()}
    assert alerts == {"APGRsuDown", "APGOverruns", "APGFallbackShare", "APGPlannerDown",
                      "APGTransportDown", "APGStaleVehicles", "APGNoStates",
                      "APGDegraded"}  # fmt: skip
