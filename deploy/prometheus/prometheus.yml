# Prometheus scrape configuration for one cyclomon daemon on this host.
#
# Debian: copy this file to /etc/prometheus/prometheus.yml (or merge the
# `cyclomon` job into yours), cyclomon-rules.yml beside it, then
# `systemctl reload prometheus`. Checked by the test command with
# `promtool check config` (which also checks the rule files named below).
global:
  # The daemon updates its gauges once per analysis block (a few seconds at
  # usual shaft speeds); a 5 s scrape sees every block without oversampling.
  scrape_interval: 5s
  evaluation_interval: 5s
  external_labels:
    # Name the site so that alerts from several sites stay apart.
    site: example-site

rule_files:
  # Relative to this file's directory.
  - cyclomon-rules.yml

# Uncomment once an Alertmanager runs (Debian: prometheus-alertmanager).
# alerting:
#   alertmanagers:
#     - static_configs:
#         - targets: ["127.0.0.1:9093"]

scrape_configs:
  - job_name: cyclomon
    # The daemon binds /metrics to loopback by default (`bind` in the
    # [metrics] section of cyclomon.toml). A Prometheus on another host needs an explicit
    # non-loopback bind there; the daemon logs that choice at start.
    static_configs:
      - targets: ["127.0.0.1:9464"]
        labels:
          instance_name: cyclomon-local
    metrics_path: /metrics
    scrape_timeout: 4s
