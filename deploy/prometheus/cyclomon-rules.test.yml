# Unit tests of cyclomon-rules.yml: `promtool test rules cyclomon-rules.test.yml`
# (run by the test command). Each test feeds synthetic series, one sample a
# minute, and states which alerts fire at a given time, with their labels and
# rendered annotations, and which do not (an empty exp_alerts).
rule_files:
  - cyclomon-rules.yml
evaluation_interval: 1m

tests:
  # Alarm levels: ok → alert → danger. Both alerts fire at danger (an
  # Alertmanager inhibit rule can mute the warning, see docs/deploy.md).
  - interval: 1m
    input_series:
      - series: 'cyclomon_alarm_level{machine="m1",indicator="housing_pin"}'
        values: '0 0 1 1 2 2'
      - series: 'cyclomon_alarm_level{machine="m1",indicator="mesh_1"}'
        values: '0 0 0 0 0 0'
    alert_rule_test:
      - eval_time: 1m
        alertname: CyclomonIndicatorAlert
        exp_alerts: []
      - eval_time: 2m
        alertname: CyclomonIndicatorAlert
        exp_alerts:
          - exp_labels: {severity: warning, machine: m1, indicator: housing_pin}
            exp_annotations:
              summary: "m1: housing_pin at alert level or above"
              description: "cyclomon judged indicator housing_pin on machine m1 at level 1 (1 alert, 2 danger). `cyclomon watch --machine m1` shows the alarm with its order, suspected component, value, limits and calibration id."
      - eval_time: 2m
        alertname: CyclomonIndicatorDanger
        exp_alerts: []
      - eval_time: 4m
        alertname: CyclomonIndicatorDanger
        exp_alerts:
          - exp_labels: {severity: critical, machine: m1, indicator: housing_pin}
            exp_annotations:
              summary: "m1: housing_pin at danger level"
              description: "Indicator housing_pin on machine m1 is over its danger limit. Plan an inspection of the suspected component."
      - eval_time: 4m
        alertname: CyclomonIndicatorAlert
        exp_alerts:
          - exp_labels: {severity: warning, machine: m1, indicator: housing_pin}
            exp_annotations:
              summary: "m1: housing_pin at alert level or above"
              description: "cyclomon judged indicator housing_pin on machine m1 at level 2 (1 alert, 2 danger). `cyclomon watch --machine m1` shows the alarm with its order, suspected component, value, limits and calibration id."

  # not_ok must last a minute before it alerts; ok and inactive never alert.
  - interval: 1m
    input_series:
      - series: 'cyclomon_machine_state{machine="m1",state="not_ok"}'
        values: '0 0 1 1 1 1'
      - series: 'cyclomon_machine_state{machine="m1",state="ok"}'
        values: '1 1 0 0 0 0'
      - series: 'cyclomon_machine_state{machine="m2",state="inactive"}'
        values: '1 1 1 1 1 1'
    alert_rule_test:
      - eval_time: 2m
        alertname: CyclomonMachineNotOk
        exp_alerts: []
      - eval_time: 3m
        alertname: CyclomonMachineNotOk
        exp_alerts:
          - exp_labels: {severity: warning, machine: m1, state: not_ok}
            exp_annotations:
              summary: "m1: sensor data not usable (not_ok)"
              description: "Machine m1 has been not_ok for over a minute; condition monitoring is suspended for it. Check the sensors, their cabling and the encoder; `cyclomon status --machine m1` tells the reason."

  # Stalled processing: m1 stops counting blocks at 5m; m2 stops too but is
  # inactive (stopped on purpose), m3 keeps going.
  - interval: 1m
    input_series:
      - series: 'cyclomon_blocks_processed_total{machine="m1"}'
        values: '0+10x5 50x15'
      - series: 'cyclomon_blocks_processed_total{machine="m2"}'
        values: '0+10x5 50x15'
      - series: 'cyclomon_machine_state{machine="m2",state="inactive"}'
        values: '0x5 1x15'
      - series: 'cyclomon_blocks_processed_total{machine="m3"}'
        values: '0+10x20'
    alert_rule_test:
      - eval_time: 8m
        alertname: CyclomonProcessingStalled
        exp_alerts: []
      - eval_time: 10m
        alertname: CyclomonProcessingStalled
        exp_alerts: []
      - eval_time: 12m
        alertname: CyclomonProcessingStalled
        exp_alerts:
          - exp_labels: {severity: warning, machine: m1}
            exp_annotations:
              summary: "m1: no analysis block processed for 5 minutes"
              description: "The pipeline of machine m1 made no progress. If no data arrives the machine is also not_ok; if data arrives, look at the daemon's log and at cyclomon_processing_load_ratio."

  # Drops, rejections and calibration failures: any increase alerts, and the
  # alert clears once the window has passed.
  - interval: 1m
    input_series:
      - series: 'cyclomon_queue_dropped_total{machine="m1",queue="accel"}'
        values: '0 0 0 3 3 3 3 3 3 3 3 3 3 3 3 3 3'
      - series: 'cyclomon_batches_rejected_total{machine="m1",stream="encoder",reason="sequence_back"}'
        values: '0 0 2 2 2'
      - series: 'cyclomon_batches_rejected_total{machine="m1",stream="accel",reason="nan"}'
        values: '0 0 0 0 0'
      - series: 'cyclomon_calibration_failures_total{machine="m1"}'
        values: '0 0 0 0 1'
    alert_rule_test:
      - eval_time: 2m
        alertname: CyclomonBatchesDropped
        exp_alerts: []
      - eval_time: 4m
        alertname: CyclomonBatchesDropped
        exp_alerts:
          - exp_labels: {severity: warning, machine: m1, queue: accel}
            exp_annotations:
              summary: "m1: batches dropped from queue accel"
              description: "3 batches were dropped from queue accel of machine m1 in 10 minutes."
      - eval_time: 16m
        alertname: CyclomonBatchesDropped
        exp_alerts: []
      - eval_time: 3m
        alertname: CyclomonBatchesRejected
        exp_alerts:
          - exp_labels: {severity: warning, machine: m1, stream: encoder, reason: sequence_back}
            exp_annotations:
              summary: "m1/encoder: batches rejected (sequence_back)"
              description: "2 batches on stream encoder of machine m1 were rejected in 10 minutes, reason sequence_back. The sensor or its gateway sends bad data."
      - eval_time: 3m
        alertname: CyclomonCalibrationFailures
        exp_alerts: []
      - eval_time: 4m
        alertname: CyclomonCalibrationFailures
        exp_alerts:
          - exp_labels: {severity: warning, machine: m1}
            exp_annotations:
              summary: "m1: threshold calibration failed"
              description: "1 failed calibration(s) in 30 minutes on machine m1; the daemon's log names the operating point and the cause."

  # Processing load above 0.8 for 5 minutes.
  - interval: 1m
    input_series:
      - series: 'cyclomon_processing_load_ratio{machine="m1"}'
        values: '0.5 0.9 0.9 0.9 0.9 0.9 0.9 0.9'
      - series: 'cyclomon_processing_load_ratio{machine="m2"}'
        values: '0.3x7'
    alert_rule_test:
      - eval_time: 5m
        alertname: CyclomonProcessingOverload
        exp_alerts: []
      - eval_time: 6m
        alertname: CyclomonProcessingOverload
        exp_alerts:
          - exp_labels: {severity: warning, machine: m1}
            exp_annotations:
              summary: "m1: processing load 90%"
              description: "Analysis of machine m1 takes more than 80 % of real time; queues will start dropping batches. Give the daemon more CPU or fewer channels."

  # Target down for a minute.
  - interval: 1m
    input_series:
      - series: 'up{job="cyclomon",instance="127.0.0.1:9464"}'
        values: '1 1 0 0 0'
    alert_rule_test:
      - eval_time: 2m
        alertname: CyclomonTargetDown
        exp_alerts: []
      - eval_time: 3m
        alertname: CyclomonTargetDown
        exp_alerts:
          - exp_labels: {severity: critical, job: cyclomon, instance: "127.0.0.1:9464"}
            exp_annotations:
              summary: "cyclomon on 127.0.0.1:9464 is not scraped"
              description: "127.0.0.1:9464 has not answered /metrics for a minute. `systemctl status cyclomon` and `journalctl -u cyclomon` tell why."
