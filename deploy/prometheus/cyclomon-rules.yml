# Alerting rules for cyclomon (metric names: docs/reference.md §8).
#
# The daemon already applies on-delay, off-delay and hysteresis to its alarm
# levels, so the condition alerts fire on the first evaluation that sees a
# level (no `for:`); the health alerts wait a little to ride out one missed
# scrape. Checked with `promtool check rules` and unit-tested with
# `promtool test rules cyclomon-rules.test.yml`.
groups:
  - name: cyclomon-condition
    rules:
      - alert: CyclomonIndicatorAlert
        # 0 ok, 1 alert, 2 danger (per machine and indicator).
        expr: cyclomon_alarm_level >= 1
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.machine }}: {{ $labels.indicator }} at alert level or above"
          description: >-
            cyclomon judged indicator {{ $labels.indicator }} on machine
            {{ $labels.machine }} at level {{ $value }} (1 alert, 2 danger).
            `cyclomon watch --machine {{ $labels.machine }}` shows the alarm with
            its order, suspected component, value, limits and calibration id.

      - alert: CyclomonIndicatorDanger
        expr: cyclomon_alarm_level == 2
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.machine }}: {{ $labels.indicator }} at danger level"
          description: >-
            Indicator {{ $labels.indicator }} on machine {{ $labels.machine }} is
            over its danger limit. Plan an inspection of the suspected component.

  - name: cyclomon-health
    rules:
      - alert: CyclomonMachineNotOk
        # The data of this machine cannot be trusted (no data, gaps, NaN,
        # clipping, flat line, stalled or missing encoder). Condition alarms
        # are suppressed meanwhile, so this one matters.
        expr: cyclomon_machine_state{state="not_ok"} == 1
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.machine }}: sensor data not usable (not_ok)"
          description: >-
            Machine {{ $labels.machine }} has been not_ok for over a minute;
            condition monitoring is suspended for it. Check the sensors, their
            cabling and the encoder; `cyclomon status --machine {{ $labels.machine }}`
            tells the reason.

      - alert: CyclomonProcessingStalled
        # No analysis block finished in 5 minutes on a machine that is not
        # stopped on purpose (inactive = speed outside the monitored window).
        expr: >-
          rate(cyclomon_blocks_processed_total[5m]) == 0
          unless on (machine) (cyclomon_machine_state{state="inactive"} == 1)
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.machine }}: no analysis block processed for 5 minutes"
          description: >-
            The pipeline of machine {{ $labels.machine }} made no progress.
            If no data arrives the machine is also not_ok; if data arrives,
            look at the daemon's log and at cyclomon_processing_load_ratio.

      - alert: CyclomonProcessingOverload
        # Time spent per block ÷ machine time between block ends: above 1 the daemon falls behind.
        expr: cyclomon_processing_load_ratio > 0.8
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.machine }}: processing load {{ $value | humanizePercentage }}"
          description: >-
            Analysis of machine {{ $labels.machine }} takes more than 80 % of
            real time; queues will start dropping batches. Give the daemon more
            CPU or fewer channels.

      - alert: CyclomonBatchesDropped
        # A bounded queue was full: sensor data was lost, so were blocks.
        expr: increase(cyclomon_queue_dropped_total[10m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.machine }}: batches dropped from queue {{ $labels.queue }}"
          description: >-
            {{ $value | printf "%.0f" }} batches were dropped from queue
            {{ $labels.queue }} of machine {{ $labels.machine }} in 10 minutes.

      - alert: CyclomonBatchesRejected
        # Bad input: undecodable payload, wrong encoding, NaN samples, zero
        # sample rate, empty or oversized batch, sequence going back...
        expr: increase(cyclomon_batches_rejected_total[10m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.machine }}/{{ $labels.stream }}: batches rejected ({{ $labels.reason }})"
          description: >-
            {{ $value | printf "%.0f" }} batches on stream {{ $labels.stream }}
            of machine {{ $labels.machine }} were rejected in 10 minutes,
            reason {{ $labels.reason }}. The sensor or its gateway sends bad data.

      - alert: CyclomonCalibrationFailures
        # The in-process model could not calibrate thresholds for an operating
        # point: that bin is judged against no fresh thresholds.
        expr: increase(cyclomon_calibration_failures_total[30m]) > 0
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.machine }}: threshold calibration failed"
          description: >-
            {{ $value | printf "%.0f" }} failed calibration(s) in 30 minutes on
            machine {{ $labels.machine }}; the daemon's log names the operating
            point and the cause.

      - alert: CyclomonTargetDown
        # Prometheus cannot scrape the daemon: it is down, restarting in a
        # loop, or its metrics listener is not where this config says.
        expr: up{job="cyclomon"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "cyclomon on {{ $labels.instance }} is not scraped"
          description: >-
            {{ $labels.instance }} has not answered /metrics for a minute.
            `systemctl status cyclomon` and `journalctl -u cyclomon` tell why.
