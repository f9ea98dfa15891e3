# promtool test rules deploy/prometheus/alerts_test.yml (tests/deploy/test_monitoring.py)
rule_files:
  - alerts.yml
evaluation_interval: 15s
tests:
  - interval: 15s
    input_series:
      - series: 'up{job="apg-rsu", instance="rsu1:8080"}'
        values: '1 1 1 0 0 0 0 0'
      - series: 'apg_ticks_total{instance="rsu1:8080"}'
        values: '0+150x40'
      - series: 'apg_overruns_total{instance="rsu1:8080"}'
        values: '0 0 0 0 1 1 1 1 1 1'
      - series: 'apg_fallback_ticks_total{instance="rsu1:8080", cause="overrun"}'
        values: '0+60x40'
      - series: 'apg_planner_up{instance="rsu1:8080"}'
        values: '1 1 0 0 0 1'
      - series: 'apg_bus_up{instance="rsu1:8080", transport="redis"}'
        values: '1 0 0 0 0 0'
      - series: 'apg_bus_up{instance="rsu1:8080", transport="zenoh"}'
        values: '1 1 1 1 1 1'
      - series: 'apg_stale_vehicles{instance="rsu1:8080"}'
        values: '0 2 2 2 2 2'
      - series: 'apg_states_accepted_total{instance="rsu1:8080"}'
        values: '0+100x10 1000x60'
      - series: 'apg_degraded{instance="rsu1:8080", reason="redis_down"}'
        values: '0 1 1 1 1 1 1 1'
    alert_rule_test:
      - eval_time: 30s
        alertname: APGRsuDown
        exp_alerts: []
      - eval_time: 90s
        alertname: APGRsuDown
        exp_alerts:
          - exp_labels: {severity: critical, job: apg-rsu, instance: "rsu1:8080"}
            exp_annotations:
              summary: "RSU rsu1:8080 does not answer its /metrics"
              description: "No scrape for 30 s: the CAVs are on their own fallback (stop before the next conflict zone)."
      - eval_time: 2m
        alertname: APGOverruns
        exp_alerts:
          - exp_labels: {severity: warning, instance: "rsu1:8080"}
            exp_annotations:
              summary: "RSU rsu1:8080: 1 ticks over budget in 5 min"
              description: "Solves missed the tick's budget (fallback advisories went out). See apg_solve_ms and the planner's host load."
      - eval_time: 1m
        alertname: APGFallbackShare
        exp_alerts: []
      - eval_time: 4m
        alertname: APGFallbackShare
        exp_alerts:
          - exp_labels: {severity: warning, instance: "rsu1:8080"}
            exp_annotations:
              summary: "RSU rsu1:8080: 40% of ticks are fallbacks"
              description: "More than a fifth of the ticks for 2 min sent fallback advisories (by cause: apg_fallback_ticks_total)."
      - eval_time: 45s
        alertname: APGPlannerDown
        exp_alerts:
          - exp_labels: {severity: critical, instance: "rsu1:8080"}
            exp_annotations:
              summary: "RSU rsu1:8080: the planner's worker is down"
              description: "Every tick sends fallbacks until the supervisor has a new worker up (apg_planner_restarts_total)."
      - eval_time: 75s
        alertname: APGPlannerDown
        exp_alerts: []
      - eval_time: 60s
        alertname: APGTransportDown
        exp_alerts:
          - exp_labels: {severity: critical, instance: "rsu1:8080", transport: redis}
            exp_annotations:
              summary: "RSU rsu1:8080: transport redis down"
              description: "The RSU retries it with back-off; vehicles on that transport get no advisories meanwhile."
      - eval_time: 60s
        alertname: APGStaleVehicles
        exp_alerts:
          - exp_labels: {severity: warning, instance: "rsu1:8080"}
            exp_annotations:
              summary: "RSU rsu1:8080: 2 vehicles not heard from"
              description: "Tracked vehicles stopped reporting for longer than stale_after_s for 30 s (radio, OBU, or a transport)."
      - eval_time: 5m
        alertname: APGNoStates
        exp_alerts: []
      - eval_time: 16m
        alertname: APGNoStates
        exp_alerts:
          - exp_labels: {severity: info, instance: "rsu1:8080"}
            exp_annotations:
              summary: "RSU rsu1:8080: no vehicle state accepted for 10 min"
              description: "Nothing came in: at a busy site a dead ingress; at night, maybe no traffic."
      - eval_time: 90s
        alertname: APGDegraded
        exp_alerts:
          - exp_labels: {severity: warning, instance: "rsu1:8080", reason: redis_down}
            exp_annotations:
              summary: "RSU rsu1:8080 degraded: redis_down"
              description: "GET /v1/health says why, with the figures."
