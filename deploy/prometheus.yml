# Prometheus scrape job for undriven-server's --metrics_port.
scrape_configs:
  - job_name: undriven
    scrape_interval: 5s
    static_configs:
      - targets: ["127.0.0.1:9464"]
