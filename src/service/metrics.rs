//! Prometheus metrics of the daemon (docs/reference.md §8) and the readiness flags of `/readyz`.
//!
//! One [`Metrics`] owns its own `prometheus::Registry` (no global state, so tests can run
//! several daemons in one process). Conventions: base units (`_seconds`, `_hertz`,
//! `_ratio`), `_total` for counters, bounded labels only — `machine` (configured ids, or
//! `unknown` for a key naming no configured machine), `stream` (`accel`, `encoder`,
//! `tacho`, `torque`), `reason` (the fixed set of [`super::ingest::RejectReason`]),
//! `queue`, `indicator`, `level`, `state`. Never a sample value, channel name from the wire
//! or a sequence number. Counted per batch or per block, never per sample (except the one
//! `samples_received_total` increment per batch by its length).

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use prometheus::{
    Encoder, GaugeVec, Histogram, HistogramOpts, HistogramVec, IntCounterVec, IntGaugeVec, Opts,
    Registry, TextEncoder,
};

/// Machine states of `cyclomon_machine_state` (one of them is 1 per machine).
/// The `level` label values of `cyclomon_alarms_published_total`, exported at 0 per machine.
pub const ALARM_LEVELS: [&str; 5] = ["ok", "alert", "danger", "not_ok", "inactive"];

pub const MACHINE_STATES: [&str; 6] = ["starting", "ok", "alert", "danger", "not_ok", "inactive"];

/// Every metric family of the daemon.
pub struct Metrics {
    registry: Registry,
    pub build_info: IntGaugeVec,
    pub samples_received: IntCounterVec,
    pub batches_received: IntCounterVec,
    pub batches_rejected: IntCounterVec,
    pub sequence_gaps: IntCounterVec,
    pub time_jumps: IntCounterVec,
    pub queue_dropped: IntCounterVec,
    pub shaft_speed: GaugeVec,
    pub indicator_value: GaugeVec,
    pub indicator_threshold: GaugeVec,
    pub alarm_level: GaugeVec,
    pub machine_state: GaugeVec,
    pub blocks_processed: IntCounterVec,
    pub block_processing: HistogramVec,
    pub alarm_publish_latency: Histogram,
    pub alarms_published: IntCounterVec,
    pub calibrations: IntCounterVec,
    pub calibration_failures: IntCounterVec,
    pub worker_failures: IntCounterVec,
    pub acknowledgements: IntCounterVec,
    /// Measured efficiency (NaN until measured, and without efficiency monitoring).
    pub efficiency: GaugeVec,
    /// The model's efficiency (the healthy reference).
    pub efficiency_model: GaugeVec,
    pub processing_load: GaugeVec,
    pub state_restored_alarms: GaugeVec,
    pub state_set_aside: IntCounterVec,
    pub state_writes: IntCounterVec,
    /// Commissioning (`machines.ID.learn`): progress in [0, 1], healthy blocks per bin,
    /// finished commissionings (the switch to the learned calibration).
    pub learning_progress: GaugeVec,
    pub learning_blocks: GaugeVec,
    pub learning_completed: IntCounterVec,
    /// Accelerometer samples dropped while waiting for the angle.
    pub backlog_dropped: IntCounterVec,
    /// Synchronous-average tests run per local family (docs/alarms.md, rule 6).
    pub localisation_tests: IntCounterVec,
    /// Tacholess machines' estimators (`angle_source = "tacholess"`).
    pub tacholess_estimates: IntCounterVec,
    pub tacholess_failures: IntCounterVec,
    pub tacholess_locked: GaugeVec,
    pub tacholess_speed: GaugeVec,
    pub tacholess_speed_sd: GaugeVec,
    pub tacholess_angle_sd: GaugeVec,
    pub tacholess_line_snr: GaugeVec,
    pub tacholess_misfit: GaugeVec,
}

/// Building a family failed (a name clash: a programming error, reported, not panicked on).
#[derive(Debug, thiserror::Error)]
#[error("cannot register metric: {0}")]
pub struct MetricsError(#[from] prometheus::Error);

impl crate::error::Classify for MetricsError {
    fn exit_code(&self) -> crate::error::ExitCode {
        crate::error::ExitCode::Runtime
    }
}

impl Metrics {
    /// Registers every family; `cyclomon_build_info{version}` is set to 1.
    pub fn new() -> Result<Self, MetricsError> {
        let registry = Registry::new();
        fn counter(
            r: &Registry,
            name: &str,
            help: &str,
            labels: &[&str],
        ) -> Result<IntCounterVec, prometheus::Error> {
            let c = IntCounterVec::new(Opts::new(name, help), labels)?;
            r.register(Box::new(c.clone()))?;
            Ok(c)
        }
        fn gauge(
            r: &Registry,
            name: &str,
            help: &str,
            labels: &[&str],
        ) -> Result<GaugeVec, prometheus::Error> {
            let g = GaugeVec::new(Opts::new(name, help), labels)?;
            r.register(Box::new(g.clone()))?;
            Ok(g)
        }
        let build_info = IntGaugeVec::new(
            Opts::new(
                "cyclomon_build_info",
                "Always 1; the label says which cyclomon version runs.",
            ),
            &["version"],
        )?;
        registry.register(Box::new(build_info.clone()))?;
        build_info.with_label_values(&[crate::VERSION]).set(1);

        let block_processing = HistogramVec::new(
            HistogramOpts::new(
                "cyclomon_block_processing_seconds",
                "Pipeline time per block: the work on every sample since the previous block (resampling, spectra, indicators, alarm state) [s].",
            )
            .buckets(vec![
                0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0,
            ]),
            &["machine"],
        )?;
        registry.register(Box::new(block_processing.clone()))?;
        let alarm_publish_latency = Histogram::with_opts(
            HistogramOpts::new(
                "cyclomon_alarm_publish_latency_seconds",
                "Time from the worker taking the batch that completed a block to the put of its alarm [s].",
            )
            .buckets(vec![
                0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 5.0,
            ]),
        )?;
        registry.register(Box::new(alarm_publish_latency.clone()))?;

        let r = &registry;
        Ok(Self {
            build_info,
            samples_received: counter(
                r,
                "cyclomon_samples_received_total",
                "Samples in accepted sensor batches.",
                &["machine", "stream"],
            )?,
            batches_received: counter(
                r,
                "cyclomon_batches_received_total",
                "Sensor batches accepted into the ingest queue.",
                &["machine", "stream"],
            )?,
            batches_rejected: counter(
                r,
                "cyclomon_batches_rejected_total",
                "Sensor batches rejected at the edge, by reason (decode, encoding, non_finite, bad_rate, empty, oversized, sequence_back, unknown_machine, unknown_channel, unexpected_stream, wrong_quantity, bad_pulses).",
                &["machine", "stream", "reason"],
            )?,
            sequence_gaps: counter(
                r,
                "cyclomon_sequence_gaps_total",
                "Forward jumps of a stream's batch sequence number (lost batches); each resets the block in hand.",
                &["machine", "stream"],
            )?,
            time_jumps: counter(
                r,
                "cyclomon_time_jumps_total",
                "Batches whose first-sample time does not follow the previous batch; each resets the block in hand.",
                &["machine", "stream"],
            )?,
            queue_dropped: counter(
                r,
                "cyclomon_queue_dropped_total",
                "Items dropped because a bounded queue was full.",
                &["machine", "queue"],
            )?,
            shaft_speed: gauge(
                r,
                "cyclomon_shaft_speed_hertz",
                "Mean input-shaft speed of the last block [Hz].",
                &["machine"],
            )?,
            indicator_value: gauge(
                r,
                "cyclomon_indicator_value",
                "Indicator value of the last block (RMS amplitude at the order, stream unit).",
                &["machine", "indicator"],
            )?,
            indicator_threshold: gauge(
                r,
                "cyclomon_indicator_threshold",
                "Indicator limit in use (level alert or danger), same unit as cyclomon_indicator_value.",
                &["machine", "indicator", "level"],
            )?,
            alarm_level: gauge(
                r,
                "cyclomon_alarm_level",
                "Alarm level of an indicator: 0 ok, 1 alert, 2 danger.",
                &["machine", "indicator"],
            )?,
            machine_state: gauge(
                r,
                "cyclomon_machine_state",
                "1 for the machine's current state (starting, ok, alert, danger, not_ok, inactive), 0 for the others.",
                &["machine", "state"],
            )?,
            blocks_processed: counter(
                r,
                "cyclomon_blocks_processed_total",
                "Analysis blocks processed.",
                &["machine"],
            )?,
            block_processing,
            alarm_publish_latency,
            alarms_published: counter(
                r,
                "cyclomon_alarms_published_total",
                "Alarms put on {prefix}/{machine}/alarm, by new level.",
                &["machine", "level"],
            )?,
            calibrations: counter(
                r,
                "cyclomon_calibrations_total",
                "Threshold calibrations run (model simulations of the healthy drive).",
                &["machine"],
            )?,
            calibration_failures: counter(
                r,
                "cyclomon_calibration_failures_total",
                "Threshold calibrations that failed.",
                &["machine"],
            )?,
            worker_failures: counter(
                r,
                "cyclomon_worker_failures_total",
                "Failures (panics) of a machine's pipeline; each restarts it, until repeated failures stop the machine.",
                &["machine"],
            )?,
            acknowledgements: counter(
                r,
                "cyclomon_acknowledgements_total",
                "Acknowledgements by outcome: accepted, or refused (no_operator, not_one_machine, empty, bad_payload, unknown_indicator, busy).",
                &["machine", "outcome"],
            )?,
            efficiency: gauge(
                r,
                "cyclomon_efficiency_ratio",
                "Measured efficiency of the drive in the last block it was measured in (0 to 1; NaN until then and without machines.ID.efficiency).",
                &["machine"],
            )?,
            efficiency_model: gauge(
                r,
                "cyclomon_efficiency_model_ratio",
                "Modelled efficiency of the drive at the current operating point (0 to 1): the reference of the efficiency indicator.",
                &["machine"],
            )?,
            processing_load: gauge(
                r,
                "cyclomon_processing_load_ratio",
                "Pipeline time per block divided by the machine time between the last two block ends (1 = just keeping up).",
                &["machine"],
            )?,
            state_restored_alarms: gauge(
                r,
                "cyclomon_state_restored_alarms",
                "Alarms of the history restored from the machine's state file at start (0: none, a first start, or not persisted).",
                &["machine"],
            )?,
            state_set_aside: counter(
                r,
                "cyclomon_state_set_aside_total",
                "State files that could not be used (truncated, corrupt, unknown version, another machine's or drive's), renamed aside at start.",
                &["machine"],
            )?,
            state_writes: counter(
                r,
                "cyclomon_state_writes_total",
                "Writes of the machine's state file by outcome: ok or failed.",
                &["machine", "outcome"],
            )?,
            learning_progress: gauge(
                r,
                "cyclomon_learning_progress_ratio",
                "Commissioning progress of a learning machine in [0, 1]: the smaller of its machine time with data over learn.hours and its least full bin's blocks over learn.min_blocks_per_bin; 1 once calibrated.",
                &["machine"],
            )?,
            learning_blocks: gauge(
                r,
                "cyclomon_learning_blocks",
                "Healthy blocks a learning machine has collected per operating-point bin (the bins its speed window and torque range allow).",
                &["machine", "bin"],
            )?,
            learning_completed: counter(
                r,
                "cyclomon_learning_completed_total",
                "Commissionings finished: the learned calibration file was written and the machine switched to it.",
                &["machine"],
            )?,
            backlog_dropped: counter(
                r,
                "cyclomon_backlog_dropped_samples_total",
                "Accelerometer samples dropped because the angle (encoder, tacho or tacholess estimate) did not cover them within the longest wait.",
                &["machine"],
            )?,
            localisation_tests: counter(
                r,
                "cyclomon_localisation_tests_total",
                "Synchronous-average tests that locate a part, per local family: run when rule 6 or a rising alarm asks, each family at most once per block.",
                &["machine", "family"],
            )?,
            tacholess_estimates: counter(
                r,
                "cyclomon_tacholess_estimates_total",
                "Windows a tacholess machine's angle estimator ran.",
                &["machine"],
            )?,
            tacholess_failures: counter(
                r,
                "cyclomon_tacholess_failures_total",
                "Estimator windows that gave no angle (no line, a speed outside hint +- tolerance, an angle that does not continue the previous window's).",
                &["machine"],
            )?,
            tacholess_locked: gauge(
                r,
                "cyclomon_tacholess_locked",
                "1 while the last estimator window gave an angle, 0 otherwise.",
                &["machine"],
            )?,
            tacholess_speed: gauge(
                r,
                "cyclomon_tacholess_speed_hertz",
                "Mean input-shaft speed of the last good estimator window [Hz] (NaN before the first).",
                &["machine"],
            )?,
            tacholess_speed_sd: gauge(
                r,
                "cyclomon_tacholess_speed_sd_hertz",
                "One standard deviation of that mean speed [Hz].",
                &["machine"],
            )?,
            tacholess_angle_sd: gauge(
                r,
                "cyclomon_tacholess_angle_sd_radians",
                "One standard deviation of the last good window's shaft angle [rad].",
                &["machine"],
            )?,
            tacholess_line_snr: gauge(
                r,
                "cyclomon_tacholess_line_snr_decibels",
                "Signal-to-noise ratio of the tracked reference line in the last good window [dB].",
                &["machine"],
            )?,
            tacholess_misfit: gauge(
                r,
                "cyclomon_tacholess_overlap_misfit_radians",
                "Phase misfit of the reference line between the last two windows over their overlap [rad RMS]; above 1 a window is refused.",
                &["machine"],
            )?,
            registry,
        })
    }

    /// Creates the label sets of a configured machine at zero, so that dashboards and alert
    /// rules see the series before the first event.
    pub fn register_machine(&self, machine: &str, streams: &[&str]) {
        for s in streams {
            self.samples_received.with_label_values(&[machine, s]);
            self.batches_received.with_label_values(&[machine, s]);
            self.sequence_gaps.with_label_values(&[machine, s]);
            self.time_jumps.with_label_values(&[machine, s]);
        }
        for level in ALARM_LEVELS {
            self.alarms_published.with_label_values(&[machine, level]);
        }
        self.queue_dropped.with_label_values(&[machine, "ingest"]);
        self.blocks_processed.with_label_values(&[machine]);
        self.calibrations.with_label_values(&[machine]);
        self.calibration_failures.with_label_values(&[machine]);
        self.worker_failures.with_label_values(&[machine]);
        self.state_restored_alarms.with_label_values(&[machine]);
        self.state_set_aside.with_label_values(&[machine]);
        for outcome in ["ok", "failed"] {
            self.state_writes.with_label_values(&[machine, outcome]);
        }
        self.backlog_dropped.with_label_values(&[machine]);
        for family in crate::drive::FaultKind::ALL {
            self.localisation_tests
                .with_label_values(&[machine, family.as_str()]);
        }
        self.set_machine_state(machine, "starting");
    }

    /// Creates a tacholess machine's estimator series: counters at 0, not locked, the
    /// estimates NaN until the first good window.
    pub fn register_tacholess(&self, machine: &str) {
        self.tacholess_estimates.with_label_values(&[machine]);
        self.tacholess_failures.with_label_values(&[machine]);
        self.tacholess_locked.with_label_values(&[machine]).set(0.0);
        for g in [
            &self.tacholess_speed,
            &self.tacholess_speed_sd,
            &self.tacholess_angle_sd,
            &self.tacholess_line_snr,
            &self.tacholess_misfit,
        ] {
            g.with_label_values(&[machine]).set(f64::NAN);
        }
    }

    /// Sets a tacholess machine's estimator gauges from its status; the counters are
    /// raised to its totals (they only grow).
    pub fn set_tacholess(&self, machine: &str, t: &crate::pipeline::tacholess::TacholessStatus) {
        let raise = |c: &IntCounterVec, total: u64| {
            let c = c.with_label_values(&[machine]);
            let now = c.get();
            if total > now {
                c.inc_by(total - now);
            }
        };
        raise(&self.tacholess_estimates, t.estimates);
        raise(&self.tacholess_failures, t.failures);
        self.tacholess_locked
            .with_label_values(&[machine])
            .set(if t.locked { 1.0 } else { 0.0 });
        for (g, v) in [
            (&self.tacholess_speed, t.speed_hz),
            (&self.tacholess_speed_sd, t.speed_sd_hz),
            (&self.tacholess_angle_sd, t.angle_sd_rad),
            (&self.tacholess_line_snr, t.line_snr_db),
            (&self.tacholess_misfit, t.overlap_misfit_rad),
        ] {
            g.with_label_values(&[machine]).set(v);
        }
    }

    /// Raises `cyclomon_backlog_dropped_samples_total{machine}` to `total`.
    pub fn set_backlog_dropped(&self, machine: &str, total: u64) {
        let c = self.backlog_dropped.with_label_values(&[machine]);
        let now = c.get();
        if total > now {
            c.inc_by(total - now);
        }
    }

    /// Raises `cyclomon_localisation_tests_total{machine, family}` to `total`.
    pub fn set_localisation_tests(&self, machine: &str, family: &str, total: u64) {
        let c = self
            .localisation_tests
            .with_label_values(&[machine, family]);
        let now = c.get();
        if total > now {
            c.inc_by(total - now);
        }
    }

    /// Sets `cyclomon_machine_state{machine, state}` to 1 for `state`, 0 for the others.
    pub fn set_machine_state(&self, machine: &str, state: &str) {
        for s in MACHINE_STATES {
            self.machine_state
                .with_label_values(&[machine, s])
                .set(if s == state { 1.0 } else { 0.0 });
        }
    }

    /// Records one processed block: count, processing time [s] and load (time ÷ block duration).
    pub fn observe_block(&self, machine: &str, processing_s: f64, block_duration_s: f64) {
        self.blocks_processed.with_label_values(&[machine]).inc();
        self.block_processing
            .with_label_values(&[machine])
            .observe(processing_s);
        if block_duration_s > 0.0 && block_duration_s.is_finite() {
            self.processing_load
                .with_label_values(&[machine])
                .set(processing_s / block_duration_s);
        }
    }

    /// The Prometheus text exposition of every family.
    pub fn render(&self) -> String {
        let mut buf = Vec::new();
        // Encoding into a Vec cannot fail for well-formed families.
        if TextEncoder::new()
            .encode(&self.registry.gather(), &mut buf)
            .is_err()
        {
            return String::new();
        }
        String::from_utf8(buf).unwrap_or_default()
    }

    /// The registry, for adding families of other stages.
    pub fn registry(&self) -> &Registry {
        &self.registry
    }
}

/// What `/readyz` waits for: the Zenoh session is open, the subscriptions are declared and
/// the first calibration is done (issue 5), and no machine's worker has stopped after
/// repeated failures (issue 12). `/healthz` only says the process serves HTTP.
#[derive(Debug, Default)]
pub struct Readiness {
    session_open: AtomicBool,
    subscriptions_declared: AtomicBool,
    calibrated: AtomicBool,
    /// Machines whose pipeline failed too often and is no longer run.
    failed: Mutex<Vec<String>>,
}

impl Readiness {
    pub fn set_session_open(&self) {
        self.session_open.store(true, Ordering::Release);
    }
    pub fn set_subscriptions_declared(&self) {
        self.subscriptions_declared.store(true, Ordering::Release);
    }
    pub fn set_calibrated(&self) {
        self.calibrated.store(true, Ordering::Release);
    }
    /// Machine `id`'s worker has given up on its pipeline: not ready until restarted.
    pub fn set_machine_failed(&self, id: &str) {
        let mut f = self.failed.lock().unwrap_or_else(|e| e.into_inner());
        if !f.iter().any(|m| m == id) {
            f.push(id.to_string());
        }
    }
    /// Every condition holds.
    pub fn is_ready(&self) -> bool {
        self.missing().is_empty()
    }
    /// The conditions that do not hold yet (for the `/readyz` body).
    pub fn missing(&self) -> Vec<String> {
        let mut m = Vec::new();
        if !self.session_open.load(Ordering::Acquire) {
            m.push("zenoh session not open");
        }
        if !self.subscriptions_declared.load(Ordering::Acquire) {
            m.push("subscriptions not declared");
        }
        if !self.calibrated.load(Ordering::Acquire) {
            m.push("first calibration not done");
        }
        let m: Vec<String> = m.into_iter().map(String::from).collect();
        let failed = self.failed.lock().unwrap_or_else(|e| e.into_inner());
        m.into_iter()
            .chain(
                failed.iter().map(|id| {
                    format!("machine {id} failed (pipeline stopped after repeated panics)")
                }),
            )
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_design_family_is_exposed_with_help() {
        let m = Metrics::new().expect("metrics");
        m.register_machine("drive1", &["accel", "encoder"]);
        m.shaft_speed.with_label_values(&["drive1"]).set(4.0);
        m.indicator_value
            .with_label_values(&["drive1", "mesh_1"])
            .set(0.1);
        m.indicator_threshold
            .with_label_values(&["drive1", "mesh_1", "alert"])
            .set(0.2);
        m.alarm_level
            .with_label_values(&["drive1", "mesh_1"])
            .set(0.0);
        m.batches_rejected
            .with_label_values(&["drive1", "accel", "decode"])
            .inc();
        m.efficiency.with_label_values(&["drive1"]).set(0.9);
        m.efficiency_model.with_label_values(&["drive1"]).set(0.9);
        m.observe_block("drive1", 0.01, 1.0);
        m.alarm_publish_latency.observe(0.002);
        m.learning_progress.with_label_values(&["drive1"]).set(0.5);
        m.learning_blocks
            .with_label_values(&["drive1", "s4.0-t20.0"])
            .set(3.0);
        m.learning_completed.with_label_values(&["drive1"]);
        m.register_tacholess("drive1");
        m.set_backlog_dropped("drive1", 7);
        m.set_localisation_tests("drive1", "housing_pin", 3);
        m.set_localisation_tests("drive1", "housing_pin", 2);
        let text = m.render();
        assert!(text.contains(
            "cyclomon_localisation_tests_total{family=\"housing_pin\",machine=\"drive1\"} 3"
        ));
        assert!(text.contains(
            "cyclomon_localisation_tests_total{family=\"disc_lobe\",machine=\"drive1\"} 0"
        ));
        assert!(text.contains("cyclomon_tacholess_locked{machine=\"drive1\"} 0"));
        assert!(text.contains("cyclomon_tacholess_speed_hertz{machine=\"drive1\"} NaN"));
        m.set_tacholess(
            "drive1",
            &crate::pipeline::tacholess::TacholessStatus {
                estimates: 5,
                failures: 2,
                locked: true,
                speed_hz: 4.0,
                speed_sd_hz: 1e-4,
                angle_sd_rad: 0.006,
                line_snr_db: 6.5,
                overlap_misfit_rad: 0.05,
                last_error: String::new(),
            },
        );
        // Counters follow the totals and never go back.
        m.set_tacholess(
            "drive1",
            &crate::pipeline::tacholess::TacholessStatus {
                estimates: 3,
                ..Default::default()
            },
        );
        m.set_backlog_dropped("drive1", 5);
        let after = m.render();
        assert!(after.contains("cyclomon_tacholess_estimates_total{machine=\"drive1\"} 5"));
        assert!(after.contains("cyclomon_tacholess_failures_total{machine=\"drive1\"} 2"));
        assert!(after.contains("cyclomon_backlog_dropped_samples_total{machine=\"drive1\"} 7"));
        for family in [
            "cyclomon_build_info",
            "cyclomon_samples_received_total",
            "cyclomon_batches_rejected_total",
            "cyclomon_sequence_gaps_total",
            "cyclomon_queue_dropped_total",
            "cyclomon_shaft_speed_hertz",
            "cyclomon_indicator_value",
            "cyclomon_indicator_threshold",
            "cyclomon_alarm_level",
            "cyclomon_machine_state",
            "cyclomon_blocks_processed_total",
            "cyclomon_block_processing_seconds",
            "cyclomon_alarm_publish_latency_seconds",
            "cyclomon_calibrations_total",
            "cyclomon_worker_failures_total",
            "cyclomon_efficiency_ratio",
            "cyclomon_efficiency_model_ratio",
            "cyclomon_processing_load_ratio",
            "cyclomon_state_restored_alarms",
            "cyclomon_state_set_aside_total",
            "cyclomon_state_writes_total",
            "cyclomon_learning_progress_ratio",
            "cyclomon_learning_blocks",
            "cyclomon_learning_completed_total",
            "cyclomon_backlog_dropped_samples_total",
            "cyclomon_tacholess_estimates_total",
            "cyclomon_tacholess_failures_total",
            "cyclomon_tacholess_locked",
            "cyclomon_tacholess_speed_hertz",
            "cyclomon_tacholess_speed_sd_hertz",
            "cyclomon_tacholess_angle_sd_radians",
            "cyclomon_tacholess_line_snr_decibels",
            "cyclomon_tacholess_overlap_misfit_radians",
        ] {
            assert!(
                text.contains(&format!("# HELP {family} ")),
                "no help for {family}"
            );
            assert!(
                text.contains(&format!("# TYPE {family} ")),
                "no type for {family}"
            );
        }
        assert!(text.contains("cyclomon_processing_load_ratio{machine=\"drive1\"} 0.01"));
        assert!(text.contains("cyclomon_machine_state{machine=\"drive1\",state=\"starting\"} 1"));
        assert!(text.contains("cyclomon_worker_failures_total{machine=\"drive1\"} 0"));
    }

    #[test]
    fn readiness_needs_all_three_conditions() {
        let r = Readiness::default();
        assert!(!r.is_ready());
        r.set_session_open();
        r.set_subscriptions_declared();
        assert_eq!(r.missing(), vec!["first calibration not done"]);
        r.set_calibrated();
        assert!(r.is_ready());
        r.set_machine_failed("drive2");
        assert!(!r.is_ready());
        assert!(r.missing()[0].contains("drive2"), "{:?}", r.missing());
    }
}
