# Prometheus scrape jobs for undriven-server's --metrics_port.
scrape_configs:
  # One server from the README (deploy/run-demo.sh, undriven-server.service).
  - job_name: undriven
    scrape_interval: 5s
    static_configs:
      - targets: ["127.0.0.1:9464"]
  # deploy/local-cluster.sh up 3 (replica i: metrics on 50150 + i).
  - job_name: undriven-local-cluster
    scrape_interval: 5s
    static_configs:
      - targets: ["127.0.0.1:50151", "127.0.0.1:50152", "127.0.0.1:50153"]
  # Kubernetes (deploy/k8s): every pod annotated prometheus.io/scrape=true.
  - job_name: undriven-kubernetes
    scrape_interval: 5s
    kubernetes_sd_configs:
      - role: pod
    relabel_configs:
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_scrape]
        action: keep
        regex: "true"
      - source_labels: [__address__, __meta_kubernetes_pod_annotation_prometheus_io_port]
        action: replace
        regex: '([^:]+)(?::\d+)?;(\d+)'
        replacement: '$1:$2'
        target_label: __address__
      - source_labels: [__meta_kubernetes_pod_name]
        target_label: pod
      - source_labels: [__meta_kubernetes_namespace]
        target_label: namespace
