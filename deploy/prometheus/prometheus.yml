# A Prometheus scraping one RSU (apg rsu --http-port 8080) and loading the alert rules.
# With HTTP tokens (docs/security.md), /metrics needs a read token: authorization below.
global:
  scrape_interval: 15s
  evaluation_interval: 15s
rule_files:
  - alerts.yml
scrape_configs:
  - job_name: apg-rsu
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:8080"]
    # authorization:
    #   type: Bearer
    #   credentials_file: /etc/prometheus/apg-read.token
