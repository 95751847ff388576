//! One machine's pipeline: checked ingest events → accelerometer samples aligned
//! with the shaft angle → order analysis per channel → [`MachineMonitor`] →
//! transitions, block reports and calibration jobs.
//!
//! Synchronous and free of I/O, clocks and Zenoh: the daemon runs one
//! [`MachinePipeline`] per machine on a worker thread, feeds it [`SensorEvent`]s in
//! arrival order plus a [`MachinePipeline::tick`] now and then, and publishes what lands
//! in the [`Outbox`]; `cyclomon analyze` feeds it the batches of a recording
//! ([`super::feed`]) and prints the same blocks. Tests drive it the same way with no
//! network.
//!
//! * **Alignment by timestamps.** Every batch carries the time of its first sample
//!   (ns since the Unix epoch) and its sample rate. The shaft angle (encoder
//!   `AngleBatch`, or a tacho `PulseBatch` turned into an angle by the streaming PCHIP
//!   of [`crate::dsp::tacho::TachoAngle`]) is kept as a time series; each accelerometer
//!   sample gets the angle at its own instant, linear between the two angle samples
//!   around it (exact when both streams share a clock, as a DAQ's channels do; the
//!   angle is smooth, so the error of linear interpolation at encoder rates is far below
//!   an encoder count). Accelerometer samples wait until the angle covers them; samples
//!   before the angle stream starts are dropped. Several accelerometer channels share
//!   the one angle stream.
//! * **Gaps.** A `Gap` event (sequence gap, time jump, restart, batches dropped on a
//!   full queue) or a change of sample rate resets the whole machine: the partial
//!   blocks and the spectrum averages of every channel, and the angle. A gap loses the
//!   block in hand but does not by itself make the machine `not_ok` (a lost batch on a
//!   busy network would otherwise make it flap); no data for `no_data_timeout` does.
//! * **Blocks.** Each channel runs [`OrderAnalysis`] (K samples/rev, R revolutions,
//!   overlap, window, exponential averaging of the power spectrum). The machine's block
//!   is the set of channel blocks that start at the same instant: per indicator the
//!   largest channel value is judged, with that channel's noise floor; the report
//!   names the channel.
//! * **Quality.** Flat line and clipping are checked on every accelerometer batch; the
//!   worst verdict since the previous block goes with the block. An encoder that does
//!   not advance while the accelerometer still shows at least a quarter of the running
//!   RMS is `encoder_stalled` (`not_ok`); with a quiet accelerometer the drive has
//!   stopped and the machine is `inactive`. No angle for `no_data_timeout` while the
//!   accelerometer streams is `encoder_missing`; no data at all is `no_data`.
//! * **Thresholds** come from the model calibration of the block's operating-point bin
//!   (speed × torque × swing class), whose model ran at the measured speed of the block
//!   that opened the bin, or along its speed trace when it varied
//!   ([`MachineMonitor`], [`crate::monitor::ModelBaseline`], [`crate::monitor::motion`]); each limit stands on the
//!   power sum of the model baseline and the channel's own noise floor at that order
//!   (as `cyclomon analyze` does).
//!
//! Units: times in ns since the Unix epoch, speeds in Hz of the input shaft
//! (negative for reversal), torques in N·m, amplitudes RMS in the stream's unit.

use std::collections::VecDeque;
use std::sync::Arc;

use super::event::{AngleBatch, PulseBatch, SampleBatch, SensorEvent};
use super::localisation::{LocalisationSettings, LocateOutcome, StreamLocaliser};
use super::record::{
    AckRecord, AlarmRecord, BlockRecord, IndicatorRecord, IndicatorStatusRecord,
    LocalisationStatusRecord, LocationRecord, ScaleState, StatusRecord, TacholessStatusRecord,
};
use super::settings::{AngleSource, PipelineSettings, TorqueSource};
use super::tacholess::{TacholessOutput, TacholessStatus, TacholessTracker};
use crate::drive::FaultKind;
use crate::drive::orders::{IndicatorKind, OrderOptions};
use crate::dsp::analysis::{BlockReport, OrderAnalysis, floor_half_width_bins};
use crate::dsp::angle::AngleUnwrapper;
use crate::dsp::tacho::TachoAngle;
use crate::monitor::alarm::{BlockInput, MachineStatus, Restored, SavedAlarms, UnknownIndicator};
use crate::monitor::calibration::{CalibrationJob, CalibrationOutcome};
use crate::monitor::diagnosis::{
    FamilyReading, Finding, SUSPECTS, Synchronous, confirm_by_synchronous_average,
    diagnose_components, located_account,
};
use crate::monitor::efficiency::{self, EfficiencyMonitor};
use crate::monitor::quality::{NotOkReason, QualityVerdict, check_samples};
use crate::monitor::threshold::Thresholds;
use crate::monitor::{
    BlockMotion, CalibrationError, Level, MachineMonitor, ModelBaseline, OperatingPoint,
    SettingsError, Transition,
};

/// Longest accelerometer backlog kept per channel while waiting for the angle [s].
const MAX_WAIT_S: f64 = 10.0;

/// Fraction of the running accelerometer RMS above which a still encoder is a stall.
const STALL_RMS_FRACTION: f64 = 0.25;

/// One channel's contribution to a machine block.
#[derive(Debug, Clone)]
struct ChannelBlock {
    channel: usize,
    report: BlockReport,
}

/// What a pipeline call produced; the caller drains it.
#[derive(Debug, Default)]
pub struct Outbox {
    /// Level transitions, complete, in the order they happened.
    pub alarms: Vec<AlarmRecord>,
    pub blocks: Vec<BlockRecord>,
    /// Calibration jobs to run off this thread, each with the source to run it on;
    /// give the outcome back with [`MachinePipeline::complete`].
    pub jobs: Vec<(CalibrationJob, Arc<ModelBaseline>)>,
    /// Human-readable notes for the log (rate changes, dropped backlog).
    pub notes: Vec<String>,
}

impl Outbox {
    pub fn is_empty(&self) -> bool {
        self.alarms.is_empty()
            && self.blocks.is_empty()
            && self.jobs.is_empty()
            && self.notes.is_empty()
    }
}

/// The shaft angle since the last reset, as a uniformly sampled time series.
#[derive(Debug)]
struct AngleSeries {
    /// Time of segment sample 0 [ns].
    start_ns: i64,
    rate: f64,
    /// Segment index of `values[0]`.
    first: u64,
    values: VecDeque<f64>,
    /// Encoder: the unwrapper; tacho: the angle generator.
    unwrap: AngleUnwrapper,
    tacho: Option<TachoAngle>,
    /// Tacho: samples the segment has spanned so far.
    tacho_samples: u64,
}

impl AngleSeries {
    fn new(start_ns: i64, rate: f64) -> Self {
        Self {
            start_ns,
            rate,
            first: 0,
            values: VecDeque::new(),
            unwrap: AngleUnwrapper::radians(),
            tacho: None,
            tacho_samples: 0,
        }
    }

    /// Segment index just after the last value.
    fn end(&self) -> u64 {
        self.first + self.values.len() as u64
    }

    /// The angle at `t_rel_ns` after `start_ns`, if covered.
    fn at(&self, t_rel_ns: f64) -> Option<f64> {
        let u = t_rel_ns * self.rate * 1e-9 - self.first as f64;
        let last = self.values.len().checked_sub(1)?;
        // Beyond the series (or not a number: a forged rate or time): not covered. The
        // last sample itself is covered exactly.
        if !(0.0..=last as f64).contains(&u) {
            return None;
        }
        let i = u.floor() as usize;
        if i == last {
            return (u == i as f64).then(|| self.values[i]);
        }
        let f = u - i as f64;
        Some(self.values[i] + f * (self.values[i + 1] - self.values[i]))
    }

    /// Whether `t_rel_ns` lies before the series (can never be covered).
    fn before(&self, t_rel_ns: f64) -> bool {
        t_rel_ns * self.rate * 1e-9 < self.first as f64
    }

    /// Drops values older than segment index `keep_from`.
    fn trim(&mut self, keep_from: u64) {
        let n = keep_from
            .saturating_sub(self.first)
            .min(self.values.len() as u64);
        self.values.drain(..n as usize);
        self.first += n;
    }

    /// The shift from a channel's sample index to this series' segment index when the
    /// channel samples on the same clock (same rate, segment starts a whole number of
    /// samples apart: an encoder and an accelerometer on one acquisition): its sample
    /// `idx` then lies exactly on the angle's sample `idx + shift`, which [`Self::at`]
    /// would interpolate to within rounding. `None` for a channel on another clock.
    fn same_clock(&self, start_ns: i64, rate: f64) -> Option<i64> {
        if rate != self.rate || !rate.is_finite() {
            return None;
        }
        let d = (start_ns - self.start_ns) as f64 * rate * 1e-9;
        let shift = d.round();
        ((d - shift).abs() <= 1e-6 && shift.abs() < 1e15).then_some(shift as i64)
    }
}

/// One accelerometer channel.
#[derive(Debug)]
struct Channel {
    name: String,
    /// Time of segment sample 0 [ns] and rate; `None` before the first batch.
    start_ns: i64,
    rate: f64,
    /// Segment index of `pending[0]`.
    next: u64,
    pending: VecDeque<f64>,
    chain: Option<OrderAnalysis>,
    /// Segment index the chain expects next (a skip resets it).
    chain_next: Option<u64>,
    /// RMS of the last batch.
    last_rms: f64,
    scratch_x: Vec<f64>,
    scratch_a: Vec<f64>,
    reports: Vec<BlockReport>,
}

impl Channel {
    fn new(name: String) -> Self {
        Self {
            name,
            start_ns: 0,
            rate: f64::NAN,
            next: 0,
            pending: VecDeque::new(),
            chain: None,
            chain_next: None,
            last_rms: f64::NAN,
            scratch_x: Vec::new(),
            scratch_a: Vec::new(),
            reports: Vec::new(),
        }
    }

    fn reset(&mut self) {
        self.rate = f64::NAN;
        self.pending.clear();
        self.next = 0;
        self.chain = None;
        self.chain_next = None;
    }
}

/// Blocks of several channels that started at the same instant.
#[derive(Debug)]
struct PendingBlock {
    start_time_s: f64,
    parts: Vec<ChannelBlock>,
}

/// False-alarm probability of the daemon's localisation test per rising alarm.
pub const LOCATION_FALSE_ALARM: f64 = 1e-3;

/// Blocks before a local family that the synchronous average did not locate for a
/// lasting finding is tested again (docs/alarms.md, rule 6): the test costs about as much
/// as a block's spectra, and a finding that does not go (an unbalanced crank's, a false
/// envelope alert) would otherwise pay it on every block.
pub const RETEST_BLOCKS: u64 = 4;

/// One machine, from ingest events to transitions.
#[derive(Debug)]
pub struct MachinePipeline {
    settings: PipelineSettings,
    monitor: MachineMonitor,
    /// Origin of the trackers' clocks [ns].
    origin_ns: Option<i64>,
    angle: Option<AngleSeries>,
    channels: Vec<Channel>,
    pending_blocks: Vec<PendingBlock>,
    baseline: Option<(f64, Arc<ModelBaseline>)>,
    torque_nm: f64,
    quality: QualityVerdict,
    blocks: u64,
    /// When the clock started, and when angle / accelerometer data last arrived [caller's clock, ns].
    started_ns: Option<i64>,
    last_angle_ns: Option<i64>,
    last_accel_ns: Option<i64>,
    /// A stream fault already reported (cleared by the data that ends it).
    reported: Option<NotOkReason>,
    /// RMS of the accelerometer over the last judged block.
    running_rms: f64,
    stalled: bool,
    suspects: Vec<Vec<String>>,
    block_revs: f64,
    /// Transitions of the call in hand, made into [`AlarmRecord`]s by [`Self::finish`].
    transitions: Vec<Transition>,
    /// Alarms handed out since start.
    alarm_sequence: u64,
    /// Efficiency monitoring (`machines.ID.efficiency`), and the suspects it names.
    efficiency: Option<EfficiencyMonitor>,
    efficiency_suspects: Vec<String>,
    /// The component alarms: each family's component, its fundamental order and its
    /// announced level (docs/alarms.md, "One alarm per suspected component").
    components: Vec<(&'static str, f64, Level)>,
    /// The findings of the last judged block, worst first.
    findings: Vec<Finding>,
    /// The finding of each component transition in `transitions`, in order (`None`: a
    /// fall), and the part located for it (a rise of a pin, lobe or roller alarm).
    pending_findings: VecDeque<(Option<Finding>, Vec<LocationRecord>)>,
    /// The synchronous averages that locate a pin, lobe or roller (`None` for a
    /// tacholess machine: its angle has no fixed zero), and the last outcome per family.
    localiser: Option<StreamLocaliser>,
    locations: Vec<(&'static str, LocateOutcome)>,
    /// The local families the synchronous average located for a finding of the last
    /// judged block (docs/alarms.md, rule 6), and the account of it: kept while a finding
    /// asks for them, so that an attribution does not flap from block to block.
    confirmed: Vec<(&'static str, String)>,
    /// The local families the synchronous average did not locate for a finding, and the
    /// block ([`Self::blocks`]) of that test: not tested again for [`RETEST_BLOCKS`].
    unlocated: Vec<(&'static str, u64)>,
    /// Synchronous-average tests run since start, per family of [`FaultKind::ALL`].
    localisation_tests: [u64; 3],
    /// What this configuration cannot judge ([`PipelineSettings::unresolved`]).
    warnings: Vec<String>,
    /// `angle_source = "tacholess"`: the estimator, made at the first batch of its channel
    /// (it needs the sample rate), and its counts across resets.
    tacholess: Option<TacholessTracker>,
    tacholess_status: TacholessStatus,
    /// Accelerometer samples dropped from a channel's backlog that waited too long for
    /// the angle, since start.
    backlog_dropped: u64,
}

impl MachinePipeline {
    pub fn new(settings: PipelineSettings) -> Result<Self, SettingsError> {
        let mut monitor = MachineMonitor::new(
            settings.machine.id.clone(),
            &settings.orders,
            settings.alarm,
            settings.cache.clone(),
        )?;
        settings.quality.validate()?;
        let tol = settings.tolerance();
        let suspects = settings
            .orders
            .iter()
            .map(|o| {
                if !matches!(o.kind, IndicatorKind::Line) {
                    return vec![o.suspect.to_owned()];
                }
                let mut s: Vec<&'static str> = settings
                    .orders
                    .iter()
                    .filter(|p| matches!(p.kind, IndicatorKind::Line))
                    .filter(|p| (p.order - o.order).abs() <= tol)
                    .map(|p| p.suspect)
                    .collect();
                s.sort_by_key(|x| SUSPECTS.iter().position(|k| k == x).unwrap_or(99));
                s.dedup();
                s.into_iter().map(String::from).collect()
            })
            .collect();
        let channels = settings
            .machine
            .accel_channels
            .iter()
            .map(|c| Channel::new(c.clone()))
            .collect();
        let efficiency = match settings.machine.efficiency {
            Some(e) => {
                let m = EfficiencyMonitor::new(&settings.machine.drive, e)
                    .map_err(|err| err.with_prefix(&format!("machines.{}", settings.machine.id)))?;
                monitor.add_given_indicator(efficiency::INDICATOR, efficiency::SUSPECT);
                Some(m)
            }
            None => None,
        };
        let components = settings
            .families
            .families
            .iter()
            .map(|f| (f.component, f.fundamental, Level::Ok))
            .collect();
        let warnings = settings.unresolved(None);
        let localiser = match settings.machine.angle_source {
            AngleSource::Tacholess(_) => None,
            _ => Some(StreamLocaliser::new(
                &settings.machine.drive,
                LocalisationSettings {
                    samples_per_rev: settings.samples_per_rev,
                    min_speed_hz: settings.machine.speed_min_hz,
                    pin_offset_deg: settings.machine.pin_offset_deg,
                    pin_discs: settings.machine.pin_fault_discs as u32,
                    roller_discs: OrderOptions::default().roller_fault_discs,
                    kinematics: OrderOptions::default().kinematics,
                    roller_defect: OrderOptions::default().roller_defect,
                    false_alarm: LOCATION_FALSE_ALARM,
                },
                settings.revs_per_block,
            )),
        };
        let mut warnings = warnings;
        for (_, why) in localiser.iter().flat_map(StreamLocaliser::untestable) {
            warnings.push(format!("localisation: {why}"));
        }
        Ok(Self {
            localiser,
            locations: Vec::new(),
            confirmed: Vec::new(),
            unlocated: Vec::new(),
            localisation_tests: [0; 3],
            components,
            findings: Vec::new(),
            pending_findings: VecDeque::new(),
            warnings,
            efficiency,
            efficiency_suspects: vec![efficiency::SUSPECT.to_owned()],
            torque_nm: settings.machine.torque.initial_nm(),
            block_revs: settings.revs_per_block as f64,
            settings,
            monitor,
            origin_ns: None,
            angle: None,
            channels,
            pending_blocks: Vec::new(),
            baseline: None,
            quality: QualityVerdict::Good,
            blocks: 0,
            started_ns: None,
            last_angle_ns: None,
            last_accel_ns: None,
            reported: None,
            running_rms: f64::NAN,
            stalled: false,
            suspects,
            transitions: Vec::new(),
            alarm_sequence: 0,
            tacholess: None,
            tacholess_status: TacholessStatus::default(),
            backlog_dropped: 0,
        })
    }

    /// A tacholess machine's estimator state (`None` for an encoder or tacho machine).
    pub fn tacholess_status(&self) -> Option<&TacholessStatus> {
        matches!(
            self.settings.machine.angle_source,
            AngleSource::Tacholess(_)
        )
        .then_some(&self.tacholess_status)
    }

    /// Accelerometer samples dropped since start because the angle did not cover them
    /// within the longest wait.
    pub fn backlog_dropped(&self) -> u64 {
        self.backlog_dropped
    }

    /// Longest a channel's samples wait for the angle [s]: for a tacholess machine at
    /// least two of its estimator's windows.
    fn max_wait_s(&self) -> f64 {
        match &self.tacholess {
            Some(t) => MAX_WAIT_S.max(2.0 * t.window_s()),
            None => MAX_WAIT_S,
        }
    }

    pub fn id(&self) -> &str {
        &self.settings.machine.id
    }

    pub fn settings(&self) -> &PipelineSettings {
        &self.settings
    }

    pub fn monitor(&self) -> &MachineMonitor {
        &self.monitor
    }

    /// The suspects an alarm on indicator `k` names: every component whose order
    /// coincides with it (within the diagnosis tolerance).
    pub fn suspects_of(&self, indicator: &str) -> &[String] {
        if self.efficiency.is_some() && indicator == efficiency::INDICATOR {
            return &self.efficiency_suspects;
        }
        if let Some(k) = self
            .settings
            .orders
            .iter()
            .position(|o| o.name == indicator && !matches!(o.kind, IndicatorKind::Line))
        {
            return self.suspects[k].as_slice();
        }
        self.settings
            .orders
            .iter()
            .position(|o| o.name == indicator)
            .map_or(&[], |k| self.suspects[k].as_slice())
    }

    /// Machine blocks judged so far.
    pub fn blocks(&self) -> u64 {
        self.blocks
    }

    /// The efficiency monitoring, if configured.
    pub fn efficiency(&self) -> Option<&EfficiencyMonitor> {
        self.efficiency.as_ref()
    }

    /// The torque now assumed [N·m].
    pub fn torque_nm(&self) -> f64 {
        self.torque_nm
    }

    /// Handles one event; `now_ns` is the caller's clock (for timeouts and transition times).
    pub fn handle(&mut self, ev: SensorEvent, now_ns: i64, out: &mut Outbox) {
        self.start_clock(now_ns);
        match ev {
            SensorEvent::Accel { channel, batch } => self.on_accel(channel, batch, now_ns, out),
            SensorEvent::Angle(b) => self.on_angle(b, now_ns, out),
            SensorEvent::Pulses(b) => self.on_pulses(b, now_ns, out),
            SensorEvent::Torque(b) => self.on_torque(&b),
            SensorEvent::Gap { .. } => self.reset_streams(),
        }
        self.finish(out);
    }

    /// Checks the timeouts: no data → `no_data`; accelerometer without angle →
    /// `encoder_missing`. Call it regularly (the daemon: every 100 ms).
    pub fn tick(&mut self, now_ns: i64, out: &mut Outbox) {
        let Some(started) = self.started_ns else {
            return;
        };
        let timeout = self.settings.no_data_timeout_ns;
        let stale = |t: Option<i64>, extra_s: f64| {
            now_ns.saturating_sub(t.unwrap_or(started))
                > timeout.saturating_add((extra_s * 1e9) as i64)
        };
        // A tacholess angle comes a window at a time, after a window's wait: it is
        // missing once no window has given one for the timeout on top of that.
        let (wait_s, missing) = match &self.tacholess {
            // The first angle comes after two windows (the second confirms the first).
            Some(t) => (2.0 * t.window_s(), NotOkReason::SpeedLost),
            None if matches!(
                self.settings.machine.angle_source,
                AngleSource::Tacholess(_)
            ) =>
            {
                (f64::INFINITY, NotOkReason::SpeedLost)
            }
            None => (0.0, NotOkReason::EncoderMissing),
        };
        let reason = match (
            stale(self.last_accel_ns, 0.0),
            stale(self.last_angle_ns, wait_s),
        ) {
            (true, _) if stale(self.last_angle_ns, 0.0) => Some(NotOkReason::NoData),
            (false, true) => Some(missing),
            _ => None,
        };
        if let Some(r) = reason
            && self.reported != Some(r)
        {
            self.reported = Some(r);
            self.monitor.report_fault(r, now_ns, &mut self.transitions);
        }
        self.finish(out);
    }

    /// Makes the machine `not_ok` for `reason` at once (the daemon: `internal_error`
    /// after its pipeline failed); the data that ends the fault clears it as usual.
    pub fn report_fault(&mut self, reason: NotOkReason, now_ns: i64, out: &mut Outbox) {
        self.reported = Some(reason);
        self.monitor
            .report_fault(reason, now_ns, &mut self.transitions);
        self.finish(out);
    }

    /// Starts the no-data clock (the daemon calls it once at start; the first event
    /// starts it otherwise).
    pub fn start_clock(&mut self, now_ns: i64) {
        self.started_ns.get_or_insert(now_ns);
    }

    /// A calibration job's outcome.
    pub fn complete(&mut self, outcome: CalibrationOutcome) -> Result<(), CalibrationError> {
        self.monitor.complete(outcome).map(|_| ())
    }

    /// Clears latched levels (one indicator, or all with `None`; see
    /// [`MachineMonitor::acknowledge`]) on behalf of `operator`; returns the indicators
    /// cleared. `out` gets each fall (marked with the operator) and then the
    /// acknowledgement event itself: indicator `machine`, the machine's level before and
    /// after, the operator and what was cleared, with the next alarm sequence number (so
    /// the history keeps every accepted acknowledgement, even one that cleared nothing).
    /// An unknown indicator changes nothing and makes no record.
    pub fn acknowledge(
        &mut self,
        indicator: Option<&str>,
        operator: &str,
        now_ns: i64,
        out: &mut Outbox,
    ) -> Result<Vec<String>, UnknownIndicator> {
        let before = self.status_record().level;
        // A component: every indicator of its family (its combs and its order lines).
        let members: Vec<String> = match indicator {
            Some(name) if self.components.iter().any(|c| c.0 == name) => self
                .settings
                .orders
                .iter()
                .filter(|o| o.suspect == name)
                .map(|o| o.name.clone())
                .collect(),
            _ => Vec::new(),
        };
        if members.is_empty() {
            self.monitor
                .acknowledge(indicator, now_ns, &mut self.transitions)?;
        } else {
            for m in &members {
                self.monitor
                    .acknowledge(Some(m), now_ns, &mut self.transitions)?;
            }
        }
        self.update_components(now_ns, true);
        let cleared: Vec<String> = self
            .transitions
            .iter()
            .map(|t| t.indicator.clone())
            .collect();
        let first = out.alarms.len();
        self.finish(out);
        for a in &mut out.alarms[first..] {
            a.acknowledgement = Some(AckRecord {
                operator: operator.to_string(),
                cleared: Vec::new(),
            });
        }
        let after = self.status_record();
        self.alarm_sequence += 1;
        out.alarms.push(AlarmRecord {
            machine: after.machine.clone(),
            indicator: "machine".to_string(),
            order: 0.0,
            suspects: Vec::new(),
            level: after.level,
            previous_level: before,
            value: f64::NAN,
            alert: f64::NAN,
            danger: f64::NAN,
            speed_hz: after.speed_hz,
            torque_nm: after.torque_nm,
            operating_point: after.operating_point.clone(),
            block_start_ns: 0,
            block_end_ns: after.last_block_end_ns,
            calibration_id: after.calibration_id.clone(),
            scale: after.scale,
            time_ns: now_ns,
            reason: None,
            alarm_sequence: self.alarm_sequence,
            latched: false,
            acknowledgement: Some(AckRecord {
                operator: operator.to_string(),
                cleared: cleared.clone(),
            }),
            evidence: Vec::new(),
            score: f64::NAN,
            explanation: String::new(),
            locations: Vec::new(),
        });
        Ok(cleared)
    }

    /// The component alarms after a judged block or an acknowledgement: drops the
    /// transitions of the order and family indicators from the alarm stream (they stay
    /// in status, metrics and on the indicator topic), diagnoses the block from the
    /// family indicators' announced levels ([`diagnose_components`]) and appends one
    /// transition per component whose level changed (with `announce`; without, the
    /// levels are only set: a restored state). Held while the machine is not active.
    fn update_components(&mut self, time_ns: i64, announce: bool) {
        let orders = &self.settings.orders;
        let factor = self.settings.cache.factors.alert();
        self.transitions
            .retain(|t| !orders.iter().any(|o| o.name == t.indicator));
        let st = self.monitor.status();
        if st.level != Level::Ok {
            return;
        }
        let readings: Vec<FamilyReading<'_>> = st
            .indicators
            .iter()
            .filter_map(|i| {
                let o = orders.iter().find(|o| o.name == i.indicator)?;
                if matches!(o.kind, IndicatorKind::Line) {
                    return None;
                }
                Some(FamilyReading {
                    indicator: &i.indicator,
                    component: o.suspect,
                    level: i.condition_level,
                    value: i.value,
                    alert: i.alert,
                    danger: i.danger,
                    healthy: i.alert / factor,
                })
            })
            .collect();
        let findings = diagnose_components(&self.settings.families, &readings);
        // Each family tested once per block at most, and only when asked (rule 6 or a
        // rising alarm's location): its fit is its own cost (a pin's over K samples, a
        // lobe's or a roller's over 29·K on the FCA 25), and a later ask in the block
        // reads its outcome.
        let locals = self.local_kinds();
        let mut tested: Vec<(FaultKind, LocateOutcome)> = Vec::new();
        let findings = match self.localiser.as_ref() {
            Some(localiser) => {
                let previous = std::mem::take(&mut self.confirmed);
                let unlocated = std::mem::take(&mut self.unlocated);
                let (confirmed, locations, still, counts) = (
                    &mut self.confirmed,
                    &mut self.locations,
                    &mut self.unlocated,
                    &mut self.localisation_tests,
                );
                let block = self.blocks;
                let tested = &mut tested;
                confirm_by_synchronous_average(&self.settings.families, findings, &mut |c| {
                    if let Some((_, why)) = previous.iter().find(|(f, _)| *f == c) {
                        confirmed.push((c, why.clone()));
                        return Synchronous::Located(why.clone());
                    }
                    // Not located at its last test, fewer than RETEST_BLOCKS ago: the
                    // same answer, without the test's cost on every block of a lasting
                    // finding (an unbalanced crank's, for one).
                    if let Some(&(_, at)) = unlocated.iter().find(|(f, _)| *f == c)
                        && block.saturating_sub(at) < RETEST_BLOCKS
                    {
                        still.push((c, at));
                        return Synchronous::NotSignificant;
                    }
                    let Some(kind) = locals.iter().copied().find(|k| k.as_str() == c) else {
                        return Synchronous::Untested;
                    };
                    test_untested(localiser, &[kind], st.speed_hz, tested, counts);
                    let Some((_, outcome)) = tested.iter().find(|(k, _)| *k == kind) else {
                        return Synchronous::Untested;
                    };
                    let answer = match outcome {
                        LocateOutcome::Located(l) => {
                            let why = located_account(
                                &l.family,
                                l.index,
                                &l.candidates,
                                l.statistic,
                                l.limit,
                                l.false_alarm,
                            );
                            confirmed.push((c, why.clone()));
                            Synchronous::Located(why)
                        }
                        LocateOutcome::NotSignificant { .. } => {
                            still.push((c, block));
                            Synchronous::NotSignificant
                        }
                        LocateOutcome::NotTested(_) => Synchronous::Untested,
                    };
                    locations.retain(|(f, _)| *f != kind.as_str());
                    locations.push((kind.as_str(), outcome.clone()));
                    answer
                })
            }
            None => findings,
        };
        for c in 0..self.components.len() {
            let (name, order, previous) = self.components[c];
            let finding = findings.iter().find(|f| f.component == name);
            let level = finding.map_or(Level::Ok, |f| f.level);
            if level == previous {
                continue;
            }
            self.components[c].2 = level;
            if !announce {
                continue;
            }
            let (value, alert, danger) = match finding.and_then(Finding::top) {
                Some(e) => (e.value, e.alert, e.danger),
                None => st
                    .indicators
                    .iter()
                    .find(|i| i.indicator == format!("comb_{name}"))
                    .map_or((f64::NAN, f64::NAN, f64::NAN), |i| {
                        (i.value, i.alert, i.danger)
                    }),
            };
            let locations = match finding {
                Some(f) if level.is_raised() && level > previous => {
                    let names: Vec<&'static str> = f.suspects.iter().map(|s| s.component).collect();
                    self.locate(&names, st.speed_hz, &mut tested)
                }
                _ => Vec::new(),
            };
            self.pending_findings
                .push_back((finding.cloned(), locations));
            self.transitions.push(Transition {
                machine: st.machine.clone(),
                indicator: name.to_owned(),
                order,
                suspect: name,
                level,
                previous_level: previous,
                value,
                alert,
                danger,
                speed_hz: st.speed_hz,
                torque_nm: st.torque_nm,
                block_start_ns: st.block_start_ns,
                block_end_ns: st.block_end_ns,
                calibration_id: st.calibration_id.clone().unwrap_or_default(),
                time_ns,
                reason: None,
            });
        }
        self.findings = findings;
    }

    /// The drive's local families (pins, lobes, rollers), the ones the synchronous average
    /// can locate.
    fn local_kinds(&self) -> Vec<FaultKind> {
        FaultKind::ALL
            .into_iter()
            .filter(|k| {
                self.settings
                    .families
                    .family(k.as_str())
                    .is_some_and(|f| f.local)
            })
            .collect()
    }

    /// Locates the parts of a rising alarm's suspects that are pins, lobes or rollers,
    /// on the machine's synchronous averages: the significant ones, in the suspects'
    /// order. The families the block has not tested yet (`tested`, rule 6's) are tested
    /// here. Every outcome, located or not and why, is kept for the status
    /// ([`Self::locations`]).
    fn locate(
        &mut self,
        suspects: &[&'static str],
        speed_hz: f64,
        tested: &mut Vec<(FaultKind, LocateOutcome)>,
    ) -> Vec<LocationRecord> {
        let kinds: Vec<FaultKind> = suspects
            .iter()
            .filter_map(|c| FaultKind::ALL.into_iter().find(|k| k.as_str() == *c))
            .collect();
        let Some(localiser) = self.localiser.as_ref() else {
            return Vec::new();
        };
        test_untested(
            localiser,
            &kinds,
            speed_hz,
            tested,
            &mut self.localisation_tests,
        );
        let mut located = Vec::new();
        for kind in kinds {
            let Some((_, outcome)) = tested.iter().find(|(k, _)| *k == kind) else {
                continue;
            };
            if let LocateOutcome::Located(l) = outcome {
                located.push(l.clone());
            }
            self.locations.retain(|(c, _)| *c != kind.as_str());
            self.locations.push((kind.as_str(), outcome.clone()));
        }
        located
    }

    /// Synchronous-average tests run since start, per local family (pin, lobe, roller):
    /// each family at most once per block, only when rule 6 or a rising alarm asks.
    pub fn localisation_tests(&self) -> [(FaultKind, u64); 3] {
        std::array::from_fn(|i| (FaultKind::ALL[i], self.localisation_tests[i]))
    }

    /// What the last rise of each pin, lobe or roller alarm located (or why not).
    pub fn locations(&self) -> &[(&'static str, LocateOutcome)] {
        &self.locations
    }

    /// The component alarms raised now, worst first.
    pub fn findings(&self) -> &[Finding] {
        &self.findings
    }

    /// What this configuration cannot judge, one sentence each.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Judge condition levels or not (while learning, see [`MachineMonitor::set_judging`]).
    pub fn set_judging(&mut self, judging: bool) {
        self.monitor.set_judging(judging);
    }

    /// The accelerometer's sample rate [Hz], once a batch has come.
    pub fn sample_rate_hz(&self) -> Option<f64> {
        self.baseline.as_ref().map(|(fs, _)| *fs)
    }

    /// Judges against a calibration file from now on (a machine that finished learning):
    /// `new` are the settings to run under (see [`PipelineSettings::with_calibration_file`]);
    /// the alarm state is kept, condition levels are judged again.
    pub fn use_settings_judging(&mut self, new: &PipelineSettings) -> Result<(), SettingsError> {
        self.reload(new)?;
        self.settings.machine.calibration = new.machine.calibration.clone();
        self.settings.machine.amplitude_scale = new.machine.amplitude_scale.clone();
        self.monitor.set_judging(true);
        Ok(())
    }

    /// The record of a machine event that is not a level change (the switch to a learned
    /// calibration): indicator `machine`, the machine's level before and after alike, the
    /// given calibration id, the next alarm sequence number. The caller names its reason.
    pub fn machine_event(&mut self, calibration_id: &str, now_ns: i64) -> AlarmRecord {
        let st = self.status_record();
        self.alarm_sequence += 1;
        AlarmRecord {
            machine: st.machine.clone(),
            indicator: "machine".to_string(),
            order: 0.0,
            suspects: Vec::new(),
            level: st.level,
            previous_level: st.level,
            value: f64::NAN,
            alert: f64::NAN,
            danger: f64::NAN,
            speed_hz: st.speed_hz,
            torque_nm: st.torque_nm,
            operating_point: st.operating_point.clone(),
            block_start_ns: 0,
            block_end_ns: st.last_block_end_ns,
            calibration_id: calibration_id.to_string(),
            scale: st.scale,
            time_ns: now_ns,
            reason: None,
            alarm_sequence: self.alarm_sequence,
            latched: false,
            acknowledgement: None,
            evidence: Vec::new(),
            score: f64::NAN,
            explanation: String::new(),
            locations: Vec::new(),
        }
    }

    /// Makes the transitions of the call in hand into complete alarm records.
    fn finish(&mut self, out: &mut Outbox) {
        if self.transitions.is_empty() {
            return;
        }
        let operating_point = self.operating_point();
        let scale = self.scale();
        let latching = self.settings.alarm.latching;
        for t in std::mem::take(&mut self.transitions) {
            self.alarm_sequence += 1;
            let component = self.components.iter().any(|c| c.0 == t.indicator);
            let (finding, locations) = if component {
                self.pending_findings.pop_front().unwrap_or_default()
            } else {
                (None, Vec::new())
            };
            let suspects = match &finding {
                Some(f) => f.suspects.iter().map(|s| s.component.to_owned()).collect(),
                None if component => vec![t.indicator.clone()],
                None => self.suspects_of(&t.indicator).to_vec(),
            };
            let (evidence, score, explanation) = match finding {
                Some(f) => (
                    f.suspects
                        .iter()
                        .flat_map(|s| s.evidence.iter().cloned())
                        .collect(),
                    f.score(),
                    f.reason,
                ),
                None => (Vec::new(), f64::NAN, String::new()),
            };
            out.alarms.push(AlarmRecord {
                evidence,
                score,
                explanation,
                suspects,
                latched: latching && t.level.is_raised(),
                operating_point: operating_point.clone(),
                scale,
                alarm_sequence: self.alarm_sequence,
                machine: t.machine,
                indicator: t.indicator,
                order: t.order,
                level: t.level,
                previous_level: t.previous_level,
                value: t.value,
                alert: t.alert,
                danger: t.danger,
                speed_hz: t.speed_hz,
                torque_nm: t.torque_nm,
                block_start_ns: t.block_start_ns,
                block_end_ns: t.block_end_ns,
                calibration_id: t.calibration_id,
                time_ns: t.time_ns,
                reason: t.reason,
                acknowledgement: None,
                locations,
            });
        }
    }

    /// Alarms handed out so far (the last `alarm_sequence`).
    pub fn alarm_sequence(&self) -> u64 {
        self.alarm_sequence
    }

    /// Continues the alarm numbering of a pipeline this one replaces (after a restart), so
    /// that subscribers never see a sequence number again.
    pub fn continue_alarm_sequence(&mut self, last: u64) {
        self.alarm_sequence = self.alarm_sequence.max(last);
    }

    /// The alarm state to keep across a restart (the daemon's state file).
    pub fn saved_alarms(&self) -> SavedAlarms {
        self.monitor.alarms().saved()
    }

    /// Takes the alarm state and the alarm numbering of a previous run of this machine
    /// (a restart): levels and latches as saved, without transitions (see
    /// [`crate::monitor::MachineAlarms::restore`]); the next alarm is numbered `sequence + 1`.
    pub fn restore_alarms(&mut self, saved: &SavedAlarms, sequence: u64) -> Restored {
        self.continue_alarm_sequence(sequence);
        let r = self.monitor.restore_alarms(saved);
        let t = self.monitor.status().block_end_ns;
        self.update_components(t, false);
        r
    }

    /// The scale amplitudes and limits are in now.
    pub fn scale(&self) -> ScaleState {
        ScaleState::of(
            &self.settings.cache.scale,
            self.monitor.status().calibration_state,
        )
    }

    /// The machine's state, complete (what the status queryable answers).
    pub fn status_record(&self) -> StatusRecord {
        let st = self.monitor.status();
        // The machine's level: not_ok / inactive as the machine, else the worst indicator.
        let level = if st.level == Level::Ok {
            st.indicators
                .iter()
                .map(|i| i.level)
                .filter(|l| l.is_condition())
                .max()
                .unwrap_or(Level::Ok)
        } else {
            st.level
        };
        StatusRecord {
            machine: st.machine.clone(),
            level,
            reason: st.reason,
            speed_hz: st.speed_hz,
            torque_nm: st.torque_nm,
            operating_point: self.operating_point(),
            last_block_end_ns: st.block_end_ns,
            blocks_processed: self.blocks,
            calibration_id: st.calibration_id.clone().unwrap_or_default(),
            scale: ScaleState::of(&self.settings.cache.scale, st.calibration_state),
            indicators: st
                .indicators
                .iter()
                .map(|i| IndicatorStatusRecord {
                    indicator: i.indicator.clone(),
                    order: i.order,
                    suspects: self.suspects_of(&i.indicator).to_vec(),
                    level: i.level,
                    held: i.condition_level,
                    value: i.value,
                    alert: i.alert,
                    danger: i.danger,
                    since_ns: i.since_ns,
                    latched: i.latched,
                })
                .collect(),
            findings: if st.level == Level::Ok {
                self.findings.clone()
            } else {
                Vec::new()
            },
            warnings: self.warnings.clone(),
            localisation: self.localiser.as_ref().map(|l| {
                let (have, want, recent) = l.progress();
                LocalisationStatusRecord {
                    reference_revolutions: have,
                    reference_needed: want,
                    recent_revolutions: recent,
                    families: self
                        .locations
                        .iter()
                        .map(|(f, o)| ((*f).to_owned(), o.clone()))
                        .collect(),
                }
            }),
            tacholess: match self.settings.machine.angle_source {
                AngleSource::Tacholess(settings) => Some(TacholessStatusRecord {
                    settings,
                    channel: self
                        .channels
                        .get(self.settings.machine.tacholess_channel)
                        .map(|c| c.name.clone())
                        .unwrap_or_default(),
                    status: self.tacholess_status.clone(),
                }),
                _ => None,
            },
        }
    }

    /// New thresholds and alarm settings, in place: alarm states are kept; every
    /// calibration is made again (new ids). Analysis settings (K, R, window) and the
    /// machine's streams are not changed by a reload.
    pub fn reload(&mut self, new: &PipelineSettings) -> Result<(), SettingsError> {
        self.monitor.reconfigure(new.alarm, new.cache.clone())?;
        self.settings.alarm = new.alarm;
        self.settings.cache = new.cache.clone();
        self.settings.no_data_timeout_ns = new.no_data_timeout_ns;
        if let TorqueSource::Fixed { nm } = new.machine.torque {
            self.torque_nm = nm;
        }
        self.settings.machine.torque = new.machine.torque;
        self.settings.machine.speed_min_hz = new.machine.speed_min_hz;
        self.settings.machine.speed_max_hz = new.machine.speed_max_hz;
        // Efficiency limits and load change in place; switching it on or off needs a
        // restart (the indicator set is fixed at start).
        if let (Some(m), Some(e)) = (self.efficiency.as_mut(), new.machine.efficiency) {
            m.set_settings(e)?;
            self.settings.machine.efficiency = Some(e);
        }
        Ok(())
    }

    /// The alarm status now.
    pub fn status(&self) -> MachineStatus {
        self.monitor.status()
    }

    /// The operating-point label of the current bin, empty if none.
    pub fn operating_point(&self) -> String {
        self.monitor
            .bin()
            .map(|b| match &self.settings.cache.file {
                // A calibration file names its bins (speed alone: `s4.0`).
                Some(f) => f.label(&b),
                None => self.settings.cache.bins.label(&b),
            })
            .unwrap_or_default()
    }

    fn origin(&mut self, t_ns: i64) -> i64 {
        *self.origin_ns.get_or_insert(t_ns)
    }

    fn reset_streams(&mut self) {
        self.angle = None;
        if let Some(t) = self.tacholess.as_mut() {
            t.reset();
        }
        for c in &mut self.channels {
            c.reset();
        }
        self.pending_blocks.clear();
        self.quality = QualityVerdict::Good;
        if let Some(e) = self.efficiency.as_mut() {
            e.reset();
        }
    }

    fn on_torque(&mut self, b: &SampleBatch) {
        if !matches!(self.settings.machine.torque, TorqueSource::Stream { .. })
            || b.values.is_empty()
        {
            return;
        }
        let mean = b.values.iter().map(|&v| f64::from(v)).sum::<f64>() / b.values.len() as f64;
        if mean.is_finite() {
            self.torque_nm = mean;
        }
        if let Some(e) = self.efficiency.as_mut() {
            e.push_torque(b.header.first_sample_ns, b.header.sample_rate_hz, &b.values);
        }
    }

    fn on_accel(&mut self, channel: usize, b: SampleBatch, now_ns: i64, out: &mut Outbox) {
        let Some(old_rate) = self.channels.get(channel).map(|c| c.rate) else {
            return;
        };
        self.last_accel_ns = Some(now_ns);
        if self.reported == Some(NotOkReason::NoData) {
            self.reported = None;
        }
        let rate = b.header.sample_rate_hz;
        if old_rate.is_finite() && old_rate != rate {
            out.notes.push(format!(
                "machine {}: channel {} changed its sample rate from {old_rate} Hz to {rate} Hz: \
                 analysis and calibration restarted",
                self.settings.machine.id, self.channels[channel].name
            ));
            self.reset_streams();
            self.baseline = None;
            let _ = self.monitor.reload(None);
        }
        self.origin(b.header.first_sample_ns);
        let v = check_samples(&b.values, &self.settings.quality);
        self.quality = self.quality.and(v);
        let ch = &mut self.channels[channel];
        if !ch.rate.is_finite() {
            ch.rate = rate;
            ch.start_ns = b.header.first_sample_ns;
            ch.next = 0;
        }
        let n = b.values.len().max(1) as f64;
        ch.last_rms = (b.values.iter().map(|&x| f64::from(x).powi(2)).sum::<f64>() / n).sqrt();
        let batch_first = ch.next + ch.pending.len() as u64;
        let ch_start_ns = ch.start_ns;
        ch.pending.extend(b.values.iter().map(|&x| f64::from(x)));
        if channel == self.settings.machine.tacholess_channel
            && let AngleSource::Tacholess(s) = self.settings.machine.angle_source
        {
            self.tacholess_angle(s, batch_first, ch_start_ns, rate, &b.values, now_ns, out);
        }
        // Bound the backlog (no angle for a long time): keep the newest max_wait_s.
        let cap = (self.max_wait_s() * rate).ceil() as usize;
        let ch = &mut self.channels[channel];
        if ch.pending.len() > cap {
            let drop = ch.pending.len() - cap;
            ch.pending.drain(..drop);
            ch.next += drop as u64;
            self.backlog_dropped += drop as u64;
        }
        if self.baseline.is_none() {
            self.baseline = Some((rate, Arc::new(self.settings.baseline(rate))));
        }
        self.drain(now_ns, out);
    }

    /// A tacholess machine's tracked channel sent `values` (segment indices `first ..` of a
    /// channel whose sample 0 is at `start_ns`): the estimator's windows that are now
    /// full become the machine's angle series.
    #[allow(clippy::too_many_arguments)]
    fn tacholess_angle(
        &mut self,
        s: crate::dsp::tacholess::TacholessSettings,
        first: u64,
        start_ns: i64,
        rate: f64,
        values: &[f32],
        now_ns: i64,
        out: &mut Outbox,
    ) {
        let t = self
            .tacholess
            .get_or_insert_with(|| TacholessTracker::new(s, rate));
        let x: Vec<f64> = values.iter().map(|&v| f64::from(v)).collect();
        let mut results = Vec::new();
        t.push(first, &x, &mut results);
        let was_locked = self.tacholess_status.locked;
        for r in results {
            match r {
                TacholessOutput::Angle {
                    first,
                    values,
                    restart,
                } => {
                    if restart || self.angle.is_none() {
                        let mut a = AngleSeries::new(start_ns, rate);
                        a.first = first;
                        self.angle = Some(a);
                    }
                    self.angle_arrived(start_ns, rate, now_ns);
                    if matches!(self.reported, Some(NotOkReason::SpeedLost)) {
                        self.reported = None;
                    }
                    if let Some(a) = self.angle.as_mut() {
                        a.values.extend(values);
                    }
                }
                TacholessOutput::Held => {}
                TacholessOutput::Failed(why) => {
                    // No angle for these samples: the next good window starts anew.
                    self.angle = None;
                    if was_locked || self.tacholess_status.failures == 0 {
                        out.notes.push(format!(
                            "machine {}: tacholess: no angle: {why}",
                            self.settings.machine.id
                        ));
                    }
                }
            }
        }
        if let Some(t) = &self.tacholess {
            let st = t.status().clone();
            if st.locked && !was_locked && st.estimates > 1 && st.failures > 0 {
                out.notes.push(format!(
                    "machine {}: tacholess: the reference line is back ({:.3} Hz)",
                    self.settings.machine.id, st.speed_hz
                ));
            }
            self.tacholess_status = st;
        }
    }

    /// An angle batch (encoder or tacho) arrived: the angle stream is alive again; a
    /// new sample rate restarts the streams.
    fn angle_arrived(&mut self, first_sample_ns: i64, rate: f64, now_ns: i64) {
        self.last_angle_ns = Some(now_ns);
        if matches!(
            self.reported,
            Some(NotOkReason::EncoderMissing | NotOkReason::NoData | NotOkReason::SpeedLost)
        ) {
            self.reported = None;
        }
        self.origin(first_sample_ns);
        if self.angle.as_ref().is_some_and(|a| a.rate != rate) {
            self.reset_streams();
        }
    }

    fn on_angle(&mut self, b: AngleBatch, now_ns: i64, out: &mut Outbox) {
        if !matches!(self.settings.machine.angle_source, AngleSource::Encoder) {
            return;
        }
        let rate = b.header.sample_rate_hz;
        self.angle_arrived(b.header.first_sample_ns, rate, now_ns);
        let a = self
            .angle
            .get_or_insert_with(|| AngleSeries::new(b.header.first_sample_ns, rate));
        let first_value = a.values.back().copied();
        // Wrapped or continuous radians: the shaft turns less than half a turn per sample.
        let unwrap = &mut a.unwrap;
        a.values
            .extend(b.angle_rad.iter().map(|&raw| unwrap.next(raw)));
        let advance = match (first_value, a.values.back()) {
            (Some(f), Some(&l)) => (l - f).abs(),
            (None, Some(&l)) => (l - a.values.front().copied().unwrap_or(l)).abs(),
            _ => 0.0,
        };
        let span_s = b.angle_rad.len() as f64 / rate;
        self.check_stall(advance, span_s, now_ns);
        self.drain(now_ns, out);
    }

    fn on_pulses(&mut self, b: PulseBatch, now_ns: i64, out: &mut Outbox) {
        let AngleSource::Tacho { pulses_per_rev } = self.settings.machine.angle_source else {
            return;
        };
        let rate = b.header.sample_rate_hz;
        self.angle_arrived(b.header.first_sample_ns, rate, now_ns);
        let a = self.angle.get_or_insert_with(|| {
            let mut s = AngleSeries::new(b.header.first_sample_ns, rate);
            s.tacho = TachoAngle::new(pulses_per_rev, rate, 0.0).ok();
            s
        });
        let base = a.tacho_samples;
        a.tacho_samples += u64::from(b.sample_count);
        let times: Vec<f64> = b
            .pulse_sample_index
            .iter()
            .map(|&i| (base + u64::from(i)) as f64 / rate)
            .collect();
        let before = a.values.back().copied();
        let mut angles = Vec::new();
        let Some(t) = a.tacho.as_mut() else {
            return;
        };
        let first = t.push_pulses(&times, &mut angles);
        if a.values.is_empty() {
            a.first = first;
        }
        a.values.extend(angles);
        let after = a.values.back().copied();
        // No pulse in a whole batch spanning more than a revolution's worth at the
        // lowest monitored speed: the shaft does not turn (or the tacho is stuck).
        let span_s = f64::from(b.sample_count) / rate;
        let advance = match (before, after) {
            (Some(x), Some(y)) => y - x,
            (None, Some(_)) => 1.0,
            _ => 0.0,
        };
        if b.pulse_sample_index.is_empty() && span_s * self.settings.machine.speed_min_hz >= 1.0 {
            self.check_stall(0.0, span_s, now_ns);
        } else if advance > 0.0 {
            self.check_stall(advance.max(1.0), span_s, now_ns);
        }
        self.drain(now_ns, out);
    }

    /// An angle batch that did not advance: a stalled encoder if the drive still
    /// vibrates, a stopped drive if it does not.
    fn check_stall(&mut self, advance_rad: f64, span_s: f64, now_ns: i64) {
        let min_adv = self.settings.quality.stall_min_advance_rad;
        if advance_rad >= min_adv || span_s <= 0.0 {
            if self.stalled {
                self.stalled = false;
                if self.reported == Some(NotOkReason::EncoderStalled) {
                    self.reported = None;
                }
            }
            return;
        }
        self.stalled = true;
        let rms = self
            .channels
            .iter()
            .map(|c| c.last_rms)
            .filter(|r| r.is_finite())
            .fold(f64::NAN, f64::max);
        let vibrating = rms.is_finite()
            && (self.running_rms.is_nan() && rms > 0.0
                || rms >= STALL_RMS_FRACTION * self.running_rms);
        if vibrating {
            if self.reported != Some(NotOkReason::EncoderStalled) {
                self.reported = Some(NotOkReason::EncoderStalled);
                self.monitor.report_fault(
                    NotOkReason::EncoderStalled,
                    now_ns,
                    &mut self.transitions,
                );
            }
        } else {
            // Stopped: judge an empty block at zero speed, which makes the machine inactive.
            let st = self.monitor.status();
            let block = BlockInput {
                block_start_ns: st.block_end_ns,
                block_end_ns: now_ns,
                time_ns: now_ns,
                point: OperatingPoint::new(0.0, self.torque_nm),
                quality: QualityVerdict::Good,
                values: &[],
                noise_floor: &[],
            };
            if self.monitor.status().level != Level::Inactive {
                let _ = self.monitor.process_block(&block, &mut self.transitions);
            }
        }
    }

    /// Feeds every accelerometer sample the angle now covers into its channel chain.
    fn drain(&mut self, now_ns: i64, out: &mut Outbox) {
        let Some(angle) = self.angle.as_ref() else {
            return;
        };
        let origin = self.origin_ns.unwrap_or(angle.start_ns);
        let floor_hw = floor_half_width_bins(1.0 / self.settings.revs_per_block.max(1) as f64);
        let mut keep_from = angle.end();
        // The localiser learns a bin's healthy reference only from judged blocks with no
        // component alarm standing.
        let healthy = self.localiser.is_some()
            && self.monitor.last_block_judged()
            && self.components.iter().all(|c| c.2 == Level::Ok);
        let bin = if self.localiser.is_some() {
            self.operating_point()
        } else {
            String::new()
        };
        for (ci, ch) in self.channels.iter_mut().enumerate() {
            if !ch.rate.is_finite() || ch.pending.is_empty() {
                continue;
            }
            let offset_ns = (ch.start_ns - angle.start_ns) as f64;
            let step_ns = 1e9 / ch.rate;
            ch.scratch_x.clear();
            ch.scratch_a.clear();
            let mut taken = 0usize;
            let mut first_idx = None;
            if let Some(shift) = angle.same_clock(ch.start_ns, ch.rate) {
                // Sample j of the backlog is the angle's sample `at0 + j`: the samples
                // before the series are dropped, those it covers copied in one go.
                let at0 = ch.next as i64 + shift - angle.first as i64;
                let len = ch.pending.len() as i64;
                let skip = (-at0).clamp(0, len);
                let end = (angle.values.len() as i64 - at0).clamp(skip, len);
                if end > skip {
                    first_idx = Some(ch.next + skip as u64);
                    let (a0, a1) = ((at0 + skip) as usize, (at0 + end) as usize);
                    extend_from_deque(&mut ch.scratch_x, &ch.pending, skip as usize, end as usize);
                    extend_from_deque(&mut ch.scratch_a, &angle.values, a0, a1);
                }
                taken = end as usize;
            } else {
                for (j, &x) in ch.pending.iter().enumerate() {
                    let idx = ch.next + j as u64;
                    let t_rel = offset_ns + idx as f64 * step_ns;
                    match angle.at(t_rel) {
                        Some(a) => {
                            first_idx.get_or_insert(idx);
                            ch.scratch_x.push(x);
                            ch.scratch_a.push(a);
                            taken = j + 1;
                        }
                        None if angle.before(t_rel) => taken = j + 1,
                        None => break,
                    }
                }
            }
            ch.pending.drain(..taken);
            ch.next += taken as u64;
            // The angle needed next for this channel.
            let t_next = offset_ns + ch.next as f64 * step_ns;
            let u_next = (t_next * angle.rate * 1e-9).floor().max(0.0) as u64;
            keep_from = keep_from.min(u_next.saturating_sub(1));
            let Some(first_idx) = first_idx else {
                continue;
            };
            if ch.chain_next != Some(first_idx) || ch.chain.is_none() {
                let t0_s = (ch.start_ns - origin) as f64 * 1e-9 + first_idx as f64 / ch.rate;
                let chain = self.settings.chain(ch.rate, t0_s);
                match &mut ch.chain {
                    Some(c) if ch.chain_next.is_some() => c.reset(t0_s),
                    _ => match OrderAnalysis::new(&chain, &self.settings.orders) {
                        Ok(c) => {
                            ch.chain = Some(c);
                            for w in self.settings.unresolved(Some(ch.rate)) {
                                if !self.warnings.contains(&w) {
                                    out.notes.push(format!(
                                        "machine {}: warning: {w}",
                                        self.settings.machine.id
                                    ));
                                    self.warnings.push(w);
                                }
                            }
                        }
                        Err(e) => {
                            out.notes.push(format!(
                                "machine {}: channel {}: the analysis cannot run at {} Hz: {e}",
                                self.settings.machine.id, ch.name, ch.rate
                            ));
                            continue;
                        }
                    },
                }
            }
            ch.chain_next = Some(first_idx + ch.scratch_x.len() as u64);
            if let Some(c) = ch.chain.as_mut() {
                // The first channel's revolutions feed the synchronous averages.
                let mut localiser = self.localiser.as_mut().filter(|_| ci == 0);
                c.push_reports_with(
                    &ch.scratch_x,
                    &ch.scratch_a,
                    floor_hw,
                    self.settings.keep_block_spectra,
                    &mut ch.reports,
                    |b| {
                        if let Some(l) = localiser.as_deref_mut() {
                            l.push_block(b, &bin, healthy);
                        }
                    },
                );
            }
        }
        let max_wait_s = self.max_wait_s();
        if let Some(a) = self.angle.as_mut() {
            a.trim(keep_from);
            // Bound the angle backlog when a channel is silent.
            let cap = (max_wait_s * a.rate).ceil() as usize;
            if a.values.len() > cap {
                let end = a.end();
                a.trim(end - cap as u64);
            }
        }
        self.collect_blocks(now_ns, out);
    }

    /// Groups channel blocks by start instant and judges complete groups.
    fn collect_blocks(&mut self, now_ns: i64, out: &mut Outbox) {
        let active = self.channels.iter().filter(|c| c.chain.is_some()).count();
        for (ci, ch) in self.channels.iter_mut().enumerate() {
            for report in ch.reports.drain(..) {
                let period = report.end_time_s - report.start_time_s;
                let tol = 0.5 * period / self.block_revs.max(1.0);
                let part = ChannelBlock {
                    channel: ci,
                    report,
                };
                match self
                    .pending_blocks
                    .iter_mut()
                    .find(|p| (p.start_time_s - part.report.start_time_s).abs() <= tol)
                {
                    Some(p) => p.parts.push(part),
                    None => self.pending_blocks.push(PendingBlock {
                        start_time_s: part.report.start_time_s,
                        parts: vec![part],
                    }),
                }
            }
        }
        self.pending_blocks
            .sort_by(|a, b| a.start_time_s.total_cmp(&b.start_time_s));
        // A group is judged when every active channel is in it, or when a later
        // group is complete (a channel missed this one).
        let complete = |p: &PendingBlock| p.parts.len() >= active.max(1);
        let Some(last_complete) = self.pending_blocks.iter().rposition(complete) else {
            return;
        };
        let ready: Vec<PendingBlock> = self.pending_blocks.drain(..=last_complete).collect();
        for g in ready {
            self.judge(g, now_ns, out);
        }
    }

    fn judge(&mut self, g: PendingBlock, now_ns: i64, out: &mut Outbox) {
        let Some(first) = g.parts.first() else {
            return;
        };
        let origin = self.origin_ns.unwrap_or(0);
        let r = &first.report;
        let to_ns = |s: f64| origin.saturating_add((s * 1e9).round() as i64);
        let block_start_ns = to_ns(r.start_time_s);
        let block_end_ns = to_ns(r.end_time_s);
        let speed_hz = r.speed.mean_hz * f64::from(r.direction);
        let n = self.settings.orders.len();
        // Per indicator the worst channel: the largest value.
        let mut values = vec![f64::NAN; n];
        let mut floors = vec![f64::NAN; n];
        let mut from = vec![0usize; n];
        for p in &g.parts {
            for (k, ind) in p.report.indicators.iter().enumerate().take(n) {
                let v = ind.amplitude_rms;
                if v.is_finite() && (values[k].is_nan() || v > values[k]) {
                    values[k] = v;
                    floors[k] = p.report.noise_floor.get(k).copied().unwrap_or(f64::NAN);
                    from[k] = p.channel;
                }
            }
        }
        let quality = std::mem::replace(&mut self.quality, QualityVerdict::Good);
        let block = BlockInput {
            block_start_ns,
            block_end_ns,
            time_ns: now_ns,
            point: OperatingPoint::new(speed_hz, self.torque_nm),
            quality,
            values: &values,
            noise_floor: &floors,
        };
        // How the shaft moved: the swing class of the bin, and where a new bin's model runs.
        let motion = BlockMotion::new(speed_hz, &r.revs);
        if let Some(job) =
            self.monitor
                .process_block_with_motion(&block, Some(&motion), &mut self.transitions)
            && let Some((_, src)) = &self.baseline
        {
            out.jobs.push((job, Arc::clone(src)));
        }
        // The efficiency over the block, judged after the orders with its own limits.
        let eff = self.efficiency.as_mut().map(|m| {
            let e = m.judge(
                block_start_ns,
                block_end_ns,
                speed_hz,
                r.speed.min_hz,
                r.speed.max_hz,
            );
            let s = m.settings();
            (
                e,
                Thresholds::new(s.alert_drop_points, s.danger_drop_points),
            )
        });
        if let Some((e, Some(limits))) = eff {
            self.monitor.judge_given(
                efficiency::INDICATOR,
                e.drop_points,
                limits,
                &mut self.transitions,
            );
        }
        self.update_components(now_ns, true);
        self.blocks += 1;
        if quality.is_good() {
            self.running_rms = g
                .parts
                .iter()
                .map(|p| self.channels[p.channel].last_rms)
                .fold(f64::NAN, f64::max);
        }
        let st = self.monitor.status();
        // Limits of this block: none when it was judged without a calibration.
        let judged = self.monitor.last_block_judged();
        let indicators = self
            .settings
            .orders
            .iter()
            .enumerate()
            .map(|(k, o)| {
                let s = st.indicators.get(k);
                let limit = |v: f64| if judged { v } else { f64::NAN };
                IndicatorRecord {
                    name: o.name.clone(),
                    family: o.family.to_owned(),
                    order: o.order,
                    channel: self.channels[from[k]].name.clone(),
                    value: values[k],
                    alert: s.map_or(f64::NAN, |s| limit(s.alert)),
                    danger: s.map_or(f64::NAN, |s| limit(s.danger)),
                    level: s.map_or(Level::NotOk, |s| s.level),
                }
            })
            .collect::<Vec<_>>();
        let mut indicators = indicators;
        if let Some((e, limits)) = eff {
            let s = st.indicators.get(n);
            indicators.push(IndicatorRecord {
                name: efficiency::INDICATOR.to_owned(),
                family: efficiency::INDICATOR.to_owned(),
                order: 0.0,
                channel: "torque".to_owned(),
                value: e.drop_points,
                alert: limits.map_or(f64::NAN, |t| t.alert),
                danger: limits.map_or(f64::NAN, |t| t.danger),
                level: s.map_or(Level::NotOk, |s| s.level),
            });
        }
        let per_channel = |f: fn(&BlockReport) -> &Vec<f64>| -> Vec<(String, Vec<f64>)> {
            g.parts
                .iter()
                .map(|p| (self.channels[p.channel].name.clone(), f(&p.report).clone()))
                .collect()
        };
        let spectra = if self.settings.keep_spectra {
            per_channel(|r| &r.averaged_rms)
        } else {
            Vec::new()
        };
        let (block_spectra, block_envelopes) = if self.settings.keep_block_spectra {
            (
                per_channel(|r| &r.block_rms),
                per_channel(|r| &r.block_envelope),
            )
        } else {
            (Vec::new(), Vec::new())
        };
        out.blocks.push(BlockRecord {
            sequence: self.blocks,
            origin_ns: origin,
            block_start_ns,
            block_end_ns,
            revolutions: self.block_revs,
            speed_hz,
            torque_nm: self.torque_nm,
            order_resolution: 1.0 / self.block_revs,
            operating_point: self.operating_point(),
            calibration_id: st.calibration_id.clone().unwrap_or_default(),
            indicators,
            spectra,
            block_spectra,
            block_envelopes,
            speed_min_hz: r.speed.min_hz,
            speed_max_hz: r.speed.max_hz,
            standstill_s: r.speed.standstill_s,
            reversals: r.speed.reversals,
            quality: quality.reason(),
            duration_s: r.end_time_s - r.start_time_s,
            efficiency: eff.map(|(e, _)| e),
        });
    }
}

/// Appends `src[from..to]` to `dst` (the deque's one or two slices, copied whole).
fn extend_from_deque(dst: &mut Vec<f64>, src: &VecDeque<f64>, from: usize, to: usize) {
    let (a, b) = src.as_slices();
    let split = a.len();
    if from < split {
        dst.extend_from_slice(&a[from..to.min(split)]);
    }
    if to > split {
        dst.extend_from_slice(&b[from.max(split) - split..to - split]);
    }
}

/// Tests the families of `kinds` that the block has not tested yet (`tested`), appends
/// their outcomes and counts each test in `counts` (indexed as [`FaultKind::ALL`]).
fn test_untested(
    localiser: &StreamLocaliser,
    kinds: &[FaultKind],
    speed_hz: f64,
    tested: &mut Vec<(FaultKind, LocateOutcome)>,
    counts: &mut [u64; 3],
) {
    let missing: Vec<FaultKind> = kinds
        .iter()
        .copied()
        .filter(|k| !tested.iter().any(|(t, _)| t == k))
        .collect();
    if missing.is_empty() {
        return;
    }
    tested.extend(localiser.locate(&missing, speed_hz));
    for k in &missing {
        if let Some(i) = FaultKind::ALL.iter().position(|a| a == k) {
            counts[i] += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(n: usize) -> AngleSeries {
        let mut a = AngleSeries::new(0, 1000.0);
        a.values.extend((0..n).map(|k| k as f64 * 0.1));
        a
    }

    #[test]
    fn the_angle_is_linear_between_samples_and_exact_at_the_last() {
        let a = series(4);
        let at = |ms: f64| a.at(ms * 1e6);
        assert_eq!(at(0.0), Some(0.0));
        assert!((at(1.5).expect("covered") - 0.15).abs() < 1e-12);
        assert_eq!(at(3.0), Some(0.30000000000000004));
        assert_eq!(at(3.5), None);
        assert_eq!(at(-1.0), None);
    }

    /// A channel on the angle's clock reads the angle's own samples: the index shift
    /// agrees with the interpolation of `at` at every covered sample, wherever the
    /// series starts, and a channel on another clock (rate, or a start between two
    /// samples) is left to `at`.
    #[test]
    fn a_channel_on_the_angle_clock_reads_its_samples() {
        let mut a = AngleSeries::new(1_000_000, 20_000.0);
        a.values.extend((0..100).map(|k| 0.37 * k as f64));
        a.trim(7);
        assert_eq!((a.first, a.values.len()), (7, 93));
        // The channel started 3 samples (150 µs) before the angle.
        let shift = a.same_clock(850_000, 20_000.0).expect("one clock");
        assert_eq!(shift, -3);
        for idx in 10u64..103 {
            let t_rel = (850_000 - 1_000_000) as f64 + idx as f64 * 50_000.0;
            let seg = (idx as i64 + shift - a.first as i64) as usize;
            let via_at = a.at(t_rel).expect("covered");
            assert!((a.values[seg] - via_at).abs() < 1e-12, "{idx}");
        }
        assert_eq!(a.same_clock(850_000, 25_600.0), None);
        assert_eq!(a.same_clock(875_000, 20_000.0), None);
    }

    #[test]
    fn a_deque_range_is_copied_across_its_wrap() {
        let mut d: VecDeque<f64> = VecDeque::with_capacity(8);
        d.extend([0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        d.drain(..4);
        d.extend([6.0, 7.0, 8.0, 9.0]);
        assert!(!d.as_slices().1.is_empty(), "the deque wraps");
        for from in 0..d.len() {
            for to in from..=d.len() {
                let mut v = vec![-1.0];
                extend_from_deque(&mut v, &d, from, to);
                let want: Vec<f64> = std::iter::once(-1.0)
                    .chain(d.range(from..to).copied())
                    .collect();
                assert_eq!(v, want, "{from}..{to}");
            }
        }
    }

    /// A forged rate or time (1e-13 Hz against 25.6 kHz, or a time 2^63 ns away) puts the
    /// sample far outside the series or makes it NaN: not covered, never an index out of
    /// bounds (issue 12: this panicked a machine's worker).
    #[test]
    fn times_far_outside_the_series_are_not_covered() {
        let a = series(4);
        for t in [1e300, f64::MAX, f64::INFINITY, f64::NAN, -1e300] {
            assert_eq!(a.at(t), None, "{t}");
        }
        assert_eq!(AngleSeries::new(0, 1000.0).at(0.0), None);
    }
}
