# Alert rules over apg rsu's /metrics (service/metrics.py). Checked in CI by
# `promtool check rules` and `promtool test rules alerts_test.yml` (tests/deploy).
# The job's name is assumed to be "apg-rsu" (deploy/prometheus/prometheus.yml).
groups:
  - name: apg-rsu
    rules:
      - alert: APGRsuDown
        expr: up{job="apg-rsu"} == 0
        for: 30s
        labels: {severity: critical}
        annotations:
          summary: "RSU {{ $labels.instance }} does not answer its /metrics"
          description: "No scrape for 30 s: the CAVs are on their own fallback (stop before the next conflict zone)."
      - alert: APGOverruns
        expr: increase(apg_overruns_total[5m]) > 0
        labels: {severity: warning}
        annotations:
          summary: "RSU {{ $labels.instance }}: {{ $value | humanize }} ticks over budget in 5 min"
          description: "Solves missed the tick's budget (fallback advisories went out). See apg_solve_ms and the planner's host load."
      - alert: APGFallbackShare
        expr: >
          sum by (instance) (rate(apg_fallback_ticks_total[5m]))
            / sum by (instance) (rate(apg_ticks_total[5m])) > 0.2
        for: 2m
        labels: {severity: warning}
        annotations:
          summary: "RSU {{ $labels.instance }}: {{ $value | humanizePercentage }} of ticks are fallbacks"
          description: "More than a fifth of the ticks for 2 min sent fallback advisories (by cause: apg_fallback_ticks_total)."
      - alert: APGPlannerDown
        expr: apg_planner_up == 0
        for: 10s
        labels: {severity: critical}
        annotations:
          summary: "RSU {{ $labels.instance }}: the planner's worker is down"
          description: "Every tick sends fallbacks until the supervisor has a new worker up (apg_planner_restarts_total)."
      - alert: APGTransportDown
        expr: apg_bus_up == 0
        for: 30s
        labels: {severity: critical}
        annotations:
          summary: "RSU {{ $labels.instance }}: transport {{ $labels.transport }} down"
          description: "The RSU retries it with back-off; vehicles on that transport get no advisories meanwhile."
      - alert: APGStaleVehicles
        expr: apg_stale_vehicles > 0
        for: 30s
        labels: {severity: warning}
        annotations:
          summary: "RSU {{ $labels.instance }}: {{ $value }} vehicles not heard from"
          description: "Tracked vehicles stopped reporting for longer than stale_after_s for 30 s (radio, OBU, or a transport)."
      - alert: APGNoStates
        expr: increase(apg_states_accepted_total[5m]) == 0
        for: 5m
        labels: {severity: info}
        annotations:
          summary: "RSU {{ $labels.instance }}: no vehicle state accepted for 10 min"
          description: "Nothing came in: at a busy site a dead ingress; at night, maybe no traffic."
      - alert: APGDegraded
        expr: max by (instance, reason) (apg_degraded) > 0
        for: 1m
        labels: {severity: warning}
        annotations:
          summary: "RSU {{ $labels.instance }} degraded: {{ $labels.reason }}"
          description: "GET /v1/health says why, with the figures."
