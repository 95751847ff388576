//! One machine's monitor: bin tracker + calibration cache + alarm state, wired
//! the way the daemon and `cyclomon analyze` both use them.
//!
//! Per block, [`MachineMonitor::process_block`]:
//!
//! 1. moves the [`BinTracker`] to the block's operating point — only for a block
//!    that can be judged (good quality, a finite point inside the speed window with
//!    its hysteresis); any other block is passed to the alarm state without a
//!    calibration, and starts no job (no model run at standstill);
//! 2. asks the [`CalibrationCache`] for the bin. The first time it hands back a
//!    [`CalibrationJob`]: the caller runs it on a worker thread and gives the
//!    outcome to [`MachineMonitor::complete`]. Until then nothing is judged, and
//!    ingestion goes on;
//! 3. judges the block with [`MachineAlarms`] against the bin's calibration;
//! 4. while the calibration learns its scale, feeds the block to it — only a block
//!    of good quality on an active machine counts as a healthy block; and until the
//!    bin's healthy noise floor is frozen, feeds it the block's measured floors
//!    ([`CalibrationCache::observe_floor`]).
//!
//! While the machine learns its calibration ([`MachineMonitor::set_judging`] false) step
//! 2–4 are left out: the block is passed to the alarm state without a calibration.
//!
//! The caller must not lose a job: a bin stays `pending` until its outcome is
//! completed (or the cache is reloaded).

use super::alarm::{
    AlarmConfig, BlockInput, MachineAlarms, MachineStatus, Restored, SavedAlarms, Transition,
    UnknownIndicator,
};
use super::calibration::{
    CacheConfig, CalibrationCache, CalibrationJob, CalibrationOutcome, CalibrationState, Lookup,
};
use super::diagnosis::Diagnosis;
use super::error::{CalibrationError, SettingsError};
use super::level::Level;
use super::motion::{BlockMotion, ModelRun};
use super::operating_point::{BinKey, BinTracker};
use crate::drive::orders::CharacteristicOrder;

/// Tracker, cache and alarm state of one machine.
#[derive(Debug)]
pub struct MachineMonitor {
    tracker: BinTracker,
    cache: CalibrationCache,
    alarms: MachineAlarms,
    names: Vec<String>,
    /// False while the machine learns its calibration (`machines.ID.learn`): no condition
    /// level is judged and no model calibration is started; data quality and the speed
    /// window still are.
    judging: bool,
}

impl MachineMonitor {
    /// `cache.indicators` is filled from `indicators` when left empty.
    pub fn new(
        machine: impl Into<String>,
        indicators: &[CharacteristicOrder],
        alarm: AlarmConfig,
        mut cache: CacheConfig,
    ) -> Result<Self, SettingsError> {
        let names: Vec<String> = indicators.iter().map(|o| o.name.clone()).collect();
        if cache.indicators.is_empty() {
            cache.indicators = names.clone();
        }
        Ok(Self {
            tracker: BinTracker::new(cache.bins),
            cache: CalibrationCache::new(cache)?,
            alarms: MachineAlarms::new(machine, indicators, alarm)?,
            names,
            judging: true,
        })
    }

    /// Judges one block, appends its transitions to `out`, and returns a calibration
    /// job to run when the block entered a bin never seen before (its model at the bin
    /// centre, steady: see [`Self::process_block_with_motion`]).
    pub fn process_block(
        &mut self,
        block: &BlockInput<'_>,
        out: &mut Vec<Transition>,
    ) -> Option<CalibrationJob> {
        self.process_block_with_motion(block, None, out)
    }

    /// [`Self::process_block`] for a block whose shaft moved as `motion` says: its
    /// speed spread picks the bin's swing class, and a new bin's job runs the model at
    /// the block's measured speed (steady) or along its speed trace (varying), at the
    /// bin's torque ([`ModelRun::for_block`]). With a calibration file the bins are
    /// the file's (speed × torque, no swing class).
    pub fn process_block_with_motion(
        &mut self,
        block: &BlockInput<'_>,
        motion: Option<&BlockMotion<'_>>,
        out: &mut Vec<Transition>,
    ) -> Option<CalibrationJob> {
        // No calibration for a point that cannot be judged: a stopped drive must not
        // start a model run at standstill.
        let w = self.alarms.config().window;
        // A calibration file made without torque bins by speed alone.
        let point = if self.cache.speed_only() {
            super::OperatingPoint::new(block.point.speed_hz, 0.0)
        } else {
            block.point
        };
        let judgeable = block.quality.is_good()
            && point.is_finite()
            && w.contains(point.speed_hz, w.hysteresis_hz);
        // Calibration files bin by speed and torque alone.
        let spread = match motion {
            Some(m) if self.cache.config().file.is_none() => m.spread,
            _ => 0.0,
        };
        let key = if judgeable {
            self.tracker
                .update_with_swing(&point, spread)
                .map(|u| u.key)
        } else {
            None
        };
        let Some(key) = key else {
            self.alarms.process_block(block, None, out);
            return None;
        };
        if !self.judging {
            self.alarms.process_block(block, None, out);
            return None;
        }
        // The model of a new bin only (a trace is built once, not every block).
        let model = motion.filter(|_| !self.cache.knows(&key)).map(|m| {
            let torque = self.cache.bins().centre(&key).torque_nm;
            ModelRun::for_block(m, key.swing_percent, torque)
        });
        let (job, learning, found) = match self.cache.request_with(key, model) {
            Lookup::Start(job) => {
                self.alarms.process_block(block, None, out);
                (Some(job), false, false)
            }
            Lookup::Found(cal) => {
                let learning = !cal.is_ready();
                self.alarms.process_block(block, Some(cal), out);
                (None, learning, true)
            }
            Lookup::Pending | Lookup::Failed(_) => {
                self.alarms.process_block(block, None, out);
                (None, false, false)
            }
        };
        let healthy = block.quality.is_good() && self.alarms.machine_level() == Level::Ok;
        if learning && healthy {
            self.learn(&key, block.values);
        }
        if found && healthy && !block.noise_floor.is_empty() {
            let named = named(&self.names, block.noise_floor);
            self.cache.observe_floor(&key, &named);
        }
        job
    }

    fn learn(&mut self, key: &BinKey, values: &[f64]) {
        let named = named(&self.names, values);
        self.cache.observe(key, &named);
    }

    /// Judge the condition levels (true, the default) or not (a machine learning its
    /// calibration: blocks still move the bin tracker, and bad data, `not_ok` and
    /// `inactive` are still announced).
    pub fn set_judging(&mut self, judging: bool) {
        self.judging = judging;
    }

    /// Whether condition levels are judged (see [`Self::set_judging`]).
    pub fn is_judging(&self) -> bool {
        self.judging
    }

    /// See [`MachineAlarms::add_given_indicator`].
    pub fn add_given_indicator(&mut self, name: impl Into<String>, suspect: &'static str) {
        self.alarms.add_given_indicator(name, suspect);
    }

    /// See [`MachineAlarms::judge_given`]; call it after [`Self::process_block`].
    pub fn judge_given(
        &mut self,
        indicator: &str,
        value: f64,
        limits: super::threshold::Thresholds,
        out: &mut Vec<Transition>,
    ) -> bool {
        self.alarms.judge_given(indicator, value, limits, out)
    }

    /// See [`MachineAlarms::report_fault`].
    pub fn report_fault(
        &mut self,
        reason: super::quality::NotOkReason,
        time_ns: i64,
        out: &mut Vec<Transition>,
    ) {
        self.alarms.report_fault(reason, time_ns, out);
    }

    /// Stores a job's outcome (see [`CalibrationCache::complete`]).
    pub fn complete(
        &mut self,
        outcome: CalibrationOutcome,
    ) -> Result<Option<CalibrationState>, CalibrationError> {
        self.cache.complete(outcome)
    }

    /// See [`MachineAlarms::acknowledge`].
    pub fn acknowledge(
        &mut self,
        indicator: Option<&str>,
        time_ns: i64,
        out: &mut Vec<Transition>,
    ) -> Result<usize, UnknownIndicator> {
        self.alarms.acknowledge(indicator, time_ns, out)
    }

    /// See [`MachineAlarms::restore`].
    pub fn restore_alarms(&mut self, saved: &SavedAlarms) -> Restored {
        self.alarms.restore(saved)
    }

    /// The alarm status, with the calibration state of the current bin as it is
    /// now (the alarm state saw it before the block's learning step).
    /// See [`MachineAlarms::last_block_judged`].
    pub fn last_block_judged(&self) -> bool {
        self.alarms.last_block_judged()
    }

    pub fn status(&self) -> MachineStatus {
        let mut st = self.alarms.status();
        if let Some(cal) = self.tracker.current().and_then(|b| self.cache.get(&b)) {
            st.calibration_id = Some(cal.id.clone());
            st.calibration_state = Some(cal.state);
        }
        st
    }

    pub fn diagnosis(&self, tolerance: f64) -> Diagnosis {
        self.alarms.diagnosis(tolerance)
    }

    /// Why the current bin's calibration failed, if it did: nothing is judged there
    /// until [`MachineMonitor::retry_calibration`] or a reload.
    pub fn calibration_failure(&self) -> Option<&CalibrationError> {
        self.tracker.current().and_then(|b| self.cache.failure(&b))
    }

    /// Lets the current bin's failed calibration start again at the next block.
    pub fn retry_calibration(&mut self) {
        if let Some(b) = self.tracker.current() {
            self.cache.retry(&b);
        }
    }

    /// The bin the machine is in, if any.
    pub fn bin(&self) -> Option<BinKey> {
        self.tracker.current()
    }

    pub fn alarms(&self) -> &MachineAlarms {
        &self.alarms
    }

    pub fn cache(&self) -> &CalibrationCache {
        &self.cache
    }

    /// New alarm and calibration settings (a configuration reload): the alarm state is
    /// kept, every calibration is made again (new ids). Checks both before changing
    /// anything, so a bad new setting leaves the monitor as it was.
    pub fn reconfigure(
        &mut self,
        alarm: AlarmConfig,
        cache: CacheConfig,
    ) -> Result<(), SettingsError> {
        alarm.validate()?;
        cache.validate()?;
        let mut cache = cache;
        if cache.indicators.is_empty() {
            cache.indicators = self.names.clone();
        }
        if cache.bins != *self.tracker.spec() {
            self.tracker = BinTracker::new(cache.bins);
        }
        self.alarms.set_config(alarm)?;
        self.cache.reload(Some(cache))
    }

    /// Settings or model reloaded: every calibration is made again (new ids).
    pub fn reload(&mut self, cache: Option<CacheConfig>) -> Result<(), SettingsError> {
        self.cache.reload(cache)
    }
}

/// Per-indicator values (in the indicators' order) with their names.
fn named<'a>(names: &'a [String], values: &[f64]) -> Vec<(&'a str, f64)> {
    names
        .iter()
        .map(String::as_str)
        .zip(values.iter().copied())
        .collect()
}
