//! The alarm state machine of one machine (docs/reference.md §6).
//!
//! ## Condition levels, per indicator
//!
//! `ok → alert → danger`, judged once per analysis block against the limits of the
//! calibration in force ([`Thresholds`]):
//!
//! * **raising** to a level needs `on_delay` consecutive judged blocks with the value
//!   *over* that level's limit (`value > limit`). The runs over `alert` and over
//!   `danger` are counted side by side, so `on_delay` blocks over `danger` go from `ok`
//!   straight to `danger` with one transition;
//! * **clearing** a level needs `off_delay` consecutive judged blocks *under* the
//!   level's limit lowered by the hysteresis (`value < clear(limit)`); the runs under
//!   `clear(danger)` and under `clear(alert)` are counted side by side too, so
//!   `danger` can fall straight to `ok`;
//! * the hysteresis is chosen in the settings: a fraction, `clear(limit) = limit ×
//!   (1 − h)`, or amplitude dB, `clear(limit) = limit × 10^(−h/20)`;
//! * **latching** (optional): the announced level never falls by itself; the live
//!   level goes on being judged as above, and [`MachineAlarms::acknowledge`] brings the
//!   announced level down to the live one (which may still be raised).
//!
//! A block that is not judged (bad quality, outside the speed window, no ready
//! calibration, a non-finite value) breaks every run: "consecutive" means
//! consecutive judged blocks. A new calibration (the operating point moved to
//! another bin) also restarts the runs, because the limits changed.
//!
//! ## Machine levels
//!
//! One state per machine above the indicators: active (`ok`), `not_ok` or `inactive`,
//! announced by a transition whose `indicator` is [`MACHINE`] (order, value and
//! limits 0, suspect empty, `reason` set for `not_ok`).
//!
//! * `not_ok`: `quality_on_delay` consecutive blocks with a bad
//!   [`QualityVerdict`] (or a non-finite speed, counted as `encoder_missing`);
//!   left after `quality_off_delay` consecutive good blocks. A bad block is never
//!   judged, even before `not_ok` is announced.
//! * `inactive`: `|speed|` outside the monitored window `[min_hz, max_hz]`; entered
//!   when it leaves the window widened by `hysteresis_hz` on each side, left when it
//!   is back inside `[min_hz, max_hz]`. The first block is judged against the plain
//!   window. Reversal is monitored like forward running (it has its own calibration
//!   bins).
//!
//! While the machine is `not_ok` or `inactive` the condition levels are held, not
//! changed and not announced: `not_ok` suppresses condition alarms. The status
//! shows the machine level as each indicator's effective level, beside the held
//! condition level. A change of `not_ok` reason without a level change is not a
//! transition (the status shows the latest reason).
//!
//! Every change of an announced level yields exactly one [`Transition`].
//! Everything starts at `ok` without a transition. Times are supplied by the caller
//! (`time_ns`); nothing here reads a clock.

use serde::{Deserialize, Serialize};

use super::calibration::{Calibration, CalibrationState};
use super::diagnosis::{Diagnosis, IndicatorLevel, diagnose};
use super::error::SettingsError;
use super::level::Level;
use super::operating_point::OperatingPoint;
use super::quality::{NotOkReason, QualityVerdict};
use super::threshold::{Factor, Thresholds, db_to_ratio};
use crate::drive::orders::CharacteristicOrder;

/// The `indicator` of a machine-level transition.
pub const MACHINE: &str = "machine";

/// How far under a limit a value must fall to clear it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Factor", into = "Factor")]
pub enum Hysteresis {
    /// `clear = limit × (1 − fraction)`, fraction in `[0, 1)`. Written as a number: `0.1`.
    Fraction(f64),
    /// `clear = limit × 10^(−dB/20)`, dB ≥ 0. Written as a string: `"1 dB"`.
    Db(f64),
}

impl Hysteresis {
    /// The clearing limit for `limit`.
    pub fn clear(&self, limit: f64) -> f64 {
        match *self {
            Hysteresis::Fraction(f) => limit * (1.0 - f),
            Hysteresis::Db(db) => limit * db_to_ratio(-db),
        }
    }

    fn validate(&self) -> Result<(), SettingsError> {
        match *self {
            Hysteresis::Fraction(f) if !(0.0..1.0).contains(&f) => Err(SettingsError::new(
                "alarm.hysteresis",
                f,
                "a fraction in [0, 1) or decibels ≥ 0 such as \"1 dB\"",
            )),
            Hysteresis::Db(db) if !(db.is_finite() && db >= 0.0) => Err(SettingsError::new(
                "alarm.hysteresis",
                format!("{db} dB"),
                "decibels ≥ 0 (finite) or a fraction in [0, 1)",
            )),
            _ => Ok(()),
        }
    }
}

impl From<Factor> for Hysteresis {
    fn from(f: Factor) -> Self {
        match f {
            Factor::Ratio(r) => Hysteresis::Fraction(r),
            Factor::Db(d) => Hysteresis::Db(d),
        }
    }
}

impl From<Hysteresis> for Factor {
    fn from(h: Hysteresis) -> Self {
        match h {
            Hysteresis::Fraction(r) => Factor::Ratio(r),
            Hysteresis::Db(d) => Factor::Db(d),
        }
    }
}

/// The monitored speed window, on `|speed|` [Hz].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeedWindow {
    pub min_hz: f64,
    pub max_hz: f64,
    /// Widening of the window before an active machine becomes inactive [Hz], ≥ 0.
    #[serde(default)]
    pub hysteresis_hz: f64,
}

impl SpeedWindow {
    /// True when `min_hz − margin ≤ |speed_hz| ≤ max_hz + margin` (false for NaN).
    pub fn contains(&self, speed_hz: f64, margin: f64) -> bool {
        let s = speed_hz.abs();
        s >= self.min_hz - margin && s <= self.max_hz + margin
    }
}

/// Settings of the alarm state machine.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlarmConfig {
    /// Consecutive judged blocks over a limit to raise it (≥ 1).
    pub on_delay: u32,
    /// Consecutive judged blocks under the cleared limit to clear it (≥ 1).
    pub off_delay: u32,
    pub hysteresis: Hysteresis,
    /// Raised levels stay until acknowledged.
    pub latching: bool,
    /// Consecutive bad blocks to announce `not_ok` (≥ 1).
    pub quality_on_delay: u32,
    /// Consecutive good blocks to leave `not_ok` (≥ 1).
    pub quality_off_delay: u32,
    pub window: SpeedWindow,
}

impl Default for AlarmConfig {
    /// 3 blocks on, 5 off, 10 % hysteresis, no latching, `not_ok` at once and left
    /// after 2 good blocks, window 0.5–50 Hz with 0.1 Hz hysteresis.
    fn default() -> Self {
        Self {
            on_delay: 3,
            off_delay: 5,
            hysteresis: Hysteresis::Fraction(0.1),
            latching: false,
            quality_on_delay: 1,
            quality_off_delay: 2,
            window: SpeedWindow {
                min_hz: 0.5,
                max_hz: 50.0,
                hysteresis_hz: 0.1,
            },
        }
    }
}

impl AlarmConfig {
    /// Checks every setting; keys are `alarm.<field>`.
    pub fn validate(&self) -> Result<(), SettingsError> {
        for (key, v) in [
            ("alarm.on_delay", self.on_delay),
            ("alarm.off_delay", self.off_delay),
            ("alarm.quality_on_delay", self.quality_on_delay),
            ("alarm.quality_off_delay", self.quality_off_delay),
        ] {
            if v == 0 {
                return Err(SettingsError::new(key, v, "a number of blocks ≥ 1"));
            }
        }
        self.hysteresis.validate()?;
        let w = &self.window;
        if !(w.min_hz.is_finite() && w.min_hz >= 0.0) {
            return Err(SettingsError::new(
                "alarm.window.min_hz",
                w.min_hz,
                "a finite speed ≥ 0 Hz",
            ));
        }
        if !(w.max_hz.is_finite() && w.max_hz > w.min_hz) {
            return Err(SettingsError::new(
                "alarm.window.max_hz",
                w.max_hz,
                format!("a finite speed > window.min_hz = {} Hz", w.min_hz),
            ));
        }
        if !(w.hysteresis_hz.is_finite() && w.hysteresis_hz >= 0.0 && w.hysteresis_hz <= w.min_hz) {
            return Err(SettingsError::new(
                "alarm.window.hysteresis_hz",
                w.hysteresis_hz,
                format!("a finite value in [0, window.min_hz = {}] Hz", w.min_hz),
            ));
        }
        Ok(())
    }
}

/// One analysis block, as the alarm machine sees it.
#[derive(Debug, Clone, Copy)]
pub struct BlockInput<'a> {
    /// Time of the block's first sample [ns since the Unix epoch].
    pub block_start_ns: i64,
    /// Time of the block's last sample [ns since the Unix epoch].
    pub block_end_ns: i64,
    /// The caller's clock when the block was judged [ns since the Unix epoch].
    pub time_ns: i64,
    pub point: OperatingPoint,
    pub quality: QualityVerdict,
    /// Indicator values (RMS amplitudes), in the order the indicators were given to
    /// [`MachineAlarms::new`]. Missing or non-finite values are not judged.
    pub values: &'a [f64],
    /// The measurement's own noise at each indicator (band RMS that noise alone
    /// gives, same order as `values`), or empty. When given, each limit stands on
    /// the power sum of the calibration's baseline and this floor,
    /// `limit × √(b² + n²) / b`: a fault order the healthy model leaves empty would
    /// otherwise get limits below the noise and alarm on a healthy drive
    /// (docs/calibration.md). Non-finite entries count as no floor.
    pub noise_floor: &'a [f64],
}

/// A change of an announced level: the fields of the `Alarm` message (docs/reference.md §6).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Transition {
    pub machine: String,
    /// The indicator's name, or [`MACHINE`] for a machine-level change.
    pub indicator: String,
    /// Events per input revolution (0 for the machine).
    pub order: f64,
    /// The suspected component (empty for the machine).
    pub suspect: &'static str,
    pub level: Level,
    pub previous_level: Level,
    /// The indicator's value in the block [RMS, the calibration's scale] (0 for the machine).
    pub value: f64,
    pub alert: f64,
    pub danger: f64,
    pub speed_hz: f64,
    pub torque_nm: f64,
    pub block_start_ns: i64,
    pub block_end_ns: i64,
    /// The calibration the value was judged against (empty if none yet).
    pub calibration_id: String,
    pub time_ns: i64,
    /// Why, for a machine entering `not_ok`.
    pub reason: Option<NotOkReason>,
}

/// One indicator in a [`MachineStatus`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IndicatorStatus {
    pub indicator: String,
    pub order: f64,
    pub suspect: &'static str,
    /// The machine level when the machine is `not_ok` or `inactive`, else `condition_level`.
    pub level: Level,
    /// The announced condition level (`ok`, `alert`, `danger`), held while suppressed.
    pub condition_level: Level,
    /// True when a latched level is above the live one (waiting for an acknowledgement).
    pub latched: bool,
    /// The last judged value (NaN before the first).
    pub value: f64,
    /// The last limits (0 before the first calibration).
    pub alert: f64,
    pub danger: f64,
    /// When the announced level last changed [ns], if ever.
    pub since_ns: Option<i64>,
}

/// A snapshot of a machine's state, for the status queryable.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MachineStatus {
    pub machine: String,
    /// `ok` (active), `not_ok` or `inactive`.
    pub level: Level,
    pub reason: Option<NotOkReason>,
    pub calibration_id: Option<String>,
    pub calibration_state: Option<CalibrationState>,
    pub speed_hz: f64,
    pub torque_nm: f64,
    pub block_start_ns: i64,
    pub block_end_ns: i64,
    pub blocks: u64,
    pub indicators: Vec<IndicatorStatus>,
}

/// An acknowledgement for an indicator the machine does not have.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("machine `{machine}` has no indicator `{indicator}` (it has: {known})")]
pub struct UnknownIndicator {
    pub machine: String,
    pub indicator: String,
    pub known: String,
}

impl crate::error::Classify for UnknownIndicator {
    fn exit_code(&self) -> crate::error::ExitCode {
        crate::error::ExitCode::DataErr
    }
}

/// One indicator's part of a [`SavedAlarms`]: its levels (a latch is `announced` above
/// `live`), when the announced level last changed, and the last value and limits (for the
/// status until the next judged block).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedIndicator {
    pub name: String,
    pub live: Level,
    pub announced: Level,
    #[serde(default)]
    pub since_ns: Option<i64>,
    #[serde(default)]
    pub value: Option<f64>,
    #[serde(default)]
    pub alert: Option<f64>,
    #[serde(default)]
    pub danger: Option<f64>,
}

/// What of a machine's alarm state outlives the process (the daemon's state file): the
/// machine level and every indicator's levels. Runs (the on/off delays counted so far)
/// are not kept: after a restart they start again, as after a gap in the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SavedAlarms {
    /// `ok` (active), `not_ok` or `inactive`.
    pub level: Level,
    #[serde(default)]
    pub reason: Option<NotOkReason>,
    pub indicators: Vec<SavedIndicator>,
}

/// What [`MachineAlarms::restore`] took and left out.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Restored {
    /// Indicators whose levels were taken.
    pub indicators: usize,
    /// Of those, how many are latched (announced above live).
    pub latched: usize,
    /// Names in the saved state that this machine no longer has (left out).
    pub unknown: Vec<String>,
}

#[derive(Debug, Clone, Copy, Default)]
struct Runs {
    over_alert: u32,
    over_danger: u32,
    under_alert: u32,
    under_danger: u32,
}

#[derive(Debug, Clone)]
struct IndicatorState {
    name: String,
    order: f64,
    suspect: &'static str,
    /// The level the delays and hysteresis give, without latching.
    live: Level,
    /// The announced level (= live unless latching).
    announced: Level,
    runs: Runs,
    value: f64,
    limits: Option<Thresholds>,
    since_ns: Option<i64>,
    /// Limits come with each value ([`MachineAlarms::judge_given`]), not from the
    /// calibration (the efficiency indicator).
    given: bool,
}

impl IndicatorState {
    /// Judges one value; returns the new live level.
    fn judge(&mut self, value: f64, t: Thresholds, cfg: &AlarmConfig) -> Level {
        let r = &mut self.runs;
        let bump = |run: &mut u32, cond: bool| *run = if cond { run.saturating_add(1) } else { 0 };
        bump(&mut r.over_alert, value > t.alert);
        bump(&mut r.over_danger, value > t.danger);
        bump(&mut r.under_alert, value < cfg.hysteresis.clear(t.alert));
        bump(&mut r.under_danger, value < cfg.hysteresis.clear(t.danger));
        let raise = if r.over_danger >= cfg.on_delay {
            Level::Danger
        } else if r.over_alert >= cfg.on_delay {
            Level::Alert
        } else {
            Level::Ok
        };
        let live = if raise > self.live {
            raise
        } else {
            match self.live {
                Level::Danger if r.under_alert >= cfg.off_delay => Level::Ok,
                Level::Danger if r.under_danger >= cfg.off_delay => Level::Alert,
                Level::Alert if r.under_alert >= cfg.off_delay => Level::Ok,
                l => l,
            }
        };
        self.live = live;
        live
    }
}

#[derive(Debug, Clone, Copy)]
struct LastBlock {
    point: OperatingPoint,
    start_ns: i64,
    end_ns: i64,
}

/// Alarm state of one machine: every indicator plus the machine level.
#[derive(Debug, Clone)]
pub struct MachineAlarms {
    machine: String,
    cfg: AlarmConfig,
    indicators: Vec<IndicatorState>,
    /// `Ok` (active), `NotOk` or `Inactive`.
    level: Level,
    reason: Option<NotOkReason>,
    bad_run: u32,
    good_run: u32,
    blocks: u64,
    /// Whether the last block was judged against a ready calibration.
    last_judged: bool,
    calibration_id: Option<String>,
    calibration_state: Option<CalibrationState>,
    last: LastBlock,
    /// Whether the last block was of good quality on an active machine (what
    /// [`MachineAlarms::judge_given`] needs).
    active: bool,
    /// `time_ns` of the last block.
    last_time_ns: i64,
}

impl MachineAlarms {
    /// A machine watching `indicators` (e.g. `DriveGeometry::characteristic_orders`).
    pub fn new(
        machine: impl Into<String>,
        indicators: &[CharacteristicOrder],
        cfg: AlarmConfig,
    ) -> Result<Self, SettingsError> {
        cfg.validate()?;
        Ok(Self {
            machine: machine.into(),
            cfg,
            indicators: indicators
                .iter()
                .map(|o| IndicatorState {
                    name: o.name.clone(),
                    order: o.order,
                    suspect: o.suspect,
                    live: Level::Ok,
                    announced: Level::Ok,
                    runs: Runs::default(),
                    value: f64::NAN,
                    limits: None,
                    since_ns: None,
                    given: false,
                })
                .collect(),
            active: false,
            last_time_ns: 0,
            level: Level::Ok,
            reason: None,
            bad_run: 0,
            good_run: 0,
            blocks: 0,
            last_judged: false,
            calibration_id: None,
            calibration_state: None,
            last: LastBlock {
                point: OperatingPoint::new(f64::NAN, f64::NAN),
                start_ns: 0,
                end_ns: 0,
            },
        })
    }

    /// New alarm settings in place (a reload): levels, runs and latches are kept;
    /// the new delays, hysteresis and window apply from the next block.
    pub fn set_config(&mut self, cfg: AlarmConfig) -> Result<(), SettingsError> {
        cfg.validate()?;
        self.cfg = cfg;
        Ok(())
    }

    pub fn machine(&self) -> &str {
        &self.machine
    }

    pub fn config(&self) -> &AlarmConfig {
        &self.cfg
    }

    /// `ok` (active), `not_ok` or `inactive`.
    /// Whether the last block was judged against a ready calibration (its limits are
    /// those of the status; otherwise the status still shows older limits).
    pub fn last_block_judged(&self) -> bool {
        self.last_judged
    }

    pub fn machine_level(&self) -> Level {
        self.level
    }

    /// The indicators' names, in value order.
    pub fn indicator_names(&self) -> impl Iterator<Item = &str> {
        self.indicators.iter().map(|i| i.name.as_str())
    }

    /// Judges one block and appends every transition it causes to `out`.
    /// `calibration` is the one for the block's bin, if the cache has it; only a
    /// ready one is judged against.
    pub fn process_block(
        &mut self,
        block: &BlockInput<'_>,
        calibration: Option<&Calibration>,
        out: &mut Vec<Transition>,
    ) {
        self.blocks += 1;
        self.last_judged = false;
        self.active = false;
        self.last_time_ns = block.time_ns;
        self.last = LastBlock {
            point: block.point,
            start_ns: block.block_start_ns,
            end_ns: block.block_end_ns,
        };
        let first = self.blocks == 1;
        let quality = if block.point.speed_hz.is_finite() {
            block.quality
        } else {
            block
                .quality
                .and(QualityVerdict::not_ok(NotOkReason::EncoderMissing))
        };

        // 1. Data quality → not_ok.
        if let Some(reason) = quality.reason() {
            self.good_run = 0;
            self.bad_run = self.bad_run.saturating_add(1);
            self.reset_runs();
            if self.level == Level::NotOk {
                self.reason = Some(reason);
            } else if self.bad_run >= self.cfg.quality_on_delay {
                self.reason = Some(reason);
                self.set_machine_level(Level::NotOk, block.time_ns, out);
            }
            return;
        }
        self.bad_run = 0;
        self.good_run = self.good_run.saturating_add(1);
        if self.level == Level::NotOk {
            if self.good_run < self.cfg.quality_off_delay {
                return;
            }
            let next = if self.cfg.window.contains(block.point.speed_hz, 0.0) {
                Level::Ok
            } else {
                Level::Inactive
            };
            self.set_machine_level(next, block.time_ns, out);
        } else {
            // 2. Speed window → inactive.
            let margin = if self.level == Level::Ok && !first {
                self.cfg.window.hysteresis_hz
            } else {
                0.0
            };
            let next = if self.cfg.window.contains(block.point.speed_hz, margin) {
                Level::Ok
            } else {
                Level::Inactive
            };
            if next != self.level {
                self.set_machine_level(next, block.time_ns, out);
            }
        }
        if self.level != Level::Ok {
            self.reset_runs();
            return;
        }
        self.active = true;

        // 3. The calibration in force (indicators with given limits do not depend on it).
        let Some(cal) = calibration else {
            self.reset_calibrated_runs();
            return;
        };
        if self.calibration_id.as_deref() != Some(cal.id.as_str()) {
            self.calibration_id = Some(cal.id.clone());
            self.reset_calibrated_runs();
        }
        self.calibration_state = Some(cal.state);
        if !cal.is_ready() {
            self.reset_calibrated_runs();
            return;
        }

        // 4. Each indicator.
        self.last_judged = true;
        for k in 0..self.indicators.len() {
            let value = block.values.get(k).copied().unwrap_or(f64::NAN);
            let ind = &mut self.indicators[k];
            if ind.given {
                continue;
            }
            let floor = block.noise_floor.get(k).copied().unwrap_or(f64::NAN);
            let Some(t) = cal.limits_with_floor(&ind.name, floor) else {
                ind.runs = Runs::default();
                continue;
            };
            ind.limits = Some(t);
            if !value.is_finite() {
                ind.runs = Runs::default();
                continue;
            }
            ind.value = value;
            let live = ind.judge(value, t, &self.cfg);
            let next = if self.cfg.latching {
                live.max(ind.announced)
            } else {
                live
            };
            if next != ind.announced {
                let previous = ind.announced;
                ind.announced = next;
                ind.since_ns = Some(block.time_ns);
                out.push(self.indicator_transition(k, previous, block.time_ns));
            }
        }
    }

    /// A stream fault found without a block (no data for too long, a sequence gap):
    /// counts as one bad block at the last block's operating point.
    pub fn report_fault(&mut self, reason: NotOkReason, time_ns: i64, out: &mut Vec<Transition>) {
        let block = BlockInput {
            block_start_ns: self.last.start_ns,
            block_end_ns: self.last.end_ns,
            time_ns,
            point: self.last.point,
            quality: QualityVerdict::not_ok(reason),
            values: &[],
            noise_floor: &[],
        };
        self.process_block(&block, None, out);
    }

    /// Brings latched levels down to the live ones: `indicator` = `None` for all.
    /// Appends a transition for every level that falls; returns how many fell.
    pub fn acknowledge(
        &mut self,
        indicator: Option<&str>,
        time_ns: i64,
        out: &mut Vec<Transition>,
    ) -> Result<usize, UnknownIndicator> {
        if let Some(name) = indicator {
            if !self.indicators.iter().any(|i| i.name == name) {
                return Err(UnknownIndicator {
                    machine: self.machine.clone(),
                    indicator: name.to_owned(),
                    known: self.indicator_names().collect::<Vec<_>>().join(", "),
                });
            }
        }
        let mut n = 0;
        for k in 0..self.indicators.len() {
            let ind = &mut self.indicators[k];
            if indicator.is_some_and(|name| name != ind.name) || ind.announced == ind.live {
                continue;
            }
            let previous = ind.announced;
            ind.announced = ind.live;
            ind.since_ns = Some(time_ns);
            out.push(self.indicator_transition(k, previous, time_ns));
            n += 1;
        }
        Ok(n)
    }

    /// The state to keep across a restart ([`SavedAlarms`]).
    pub fn saved(&self) -> SavedAlarms {
        let finite = |v: f64| v.is_finite().then_some(v);
        SavedAlarms {
            level: self.level,
            reason: self.reason,
            indicators: self
                .indicators
                .iter()
                .map(|i| SavedIndicator {
                    name: i.name.clone(),
                    live: i.live,
                    announced: i.announced,
                    since_ns: i.since_ns,
                    value: finite(i.value),
                    alert: i.limits.map(|t| t.alert),
                    danger: i.limits.map(|t| t.danger),
                })
                .collect(),
        }
    }

    /// Takes the levels and latches of a saved state (a restart), without a transition:
    /// they were announced before. Indicators are matched by name; a saved indicator the
    /// machine no longer has is left out (and named in the result), one the saved state
    /// lacks stays `ok`. A condition level on an indicator (`not_ok`, `inactive`) or a
    /// machine level that is a condition (`alert`, `danger`) is not a state this machine
    /// can be in and is taken as `ok`. The runs start again.
    pub fn restore(&mut self, saved: &SavedAlarms) -> Restored {
        let condition = |l: Level| if l.is_condition() { l } else { Level::Ok };
        self.level = match saved.level {
            l @ (Level::NotOk | Level::Inactive) => l,
            _ => Level::Ok,
        };
        self.reason = if self.level == Level::NotOk {
            saved.reason
        } else {
            None
        };
        self.bad_run = 0;
        self.good_run = 0;
        let mut r = Restored::default();
        for s in &saved.indicators {
            let Some(ind) = self.indicators.iter_mut().find(|i| i.name == s.name) else {
                r.unknown.push(s.name.clone());
                continue;
            };
            ind.live = condition(s.live);
            ind.announced = condition(s.announced).max(ind.live);
            ind.since_ns = s.since_ns;
            ind.value = s.value.unwrap_or(f64::NAN);
            ind.limits = match (s.alert, s.danger) {
                (Some(alert), Some(danger)) => Some(Thresholds { alert, danger }),
                _ => None,
            };
            ind.runs = Runs::default();
            r.indicators += 1;
            if ind.announced != ind.live {
                r.latched += 1;
            }
        }
        r
    }

    /// A snapshot of every indicator's state.
    pub fn status(&self) -> MachineStatus {
        MachineStatus {
            machine: self.machine.clone(),
            level: self.level,
            reason: if self.level == Level::NotOk {
                self.reason
            } else {
                None
            },
            calibration_id: self.calibration_id.clone(),
            calibration_state: self.calibration_state,
            speed_hz: self.last.point.speed_hz,
            torque_nm: self.last.point.torque_nm,
            block_start_ns: self.last.start_ns,
            block_end_ns: self.last.end_ns,
            blocks: self.blocks,
            indicators: self
                .indicators
                .iter()
                .map(|i| IndicatorStatus {
                    indicator: i.name.clone(),
                    order: i.order,
                    suspect: i.suspect,
                    level: if self.level == Level::Ok {
                        i.announced
                    } else {
                        self.level
                    },
                    condition_level: i.announced,
                    latched: i.announced != i.live,
                    value: i.value,
                    alert: i.limits.map_or(0.0, |t| t.alert),
                    danger: i.limits.map_or(0.0, |t| t.danger),
                    since_ns: i.since_ns,
                })
                .collect(),
        }
    }

    /// The machine's diagnosis from the announced levels (docs/reference.md §4).
    pub fn diagnosis(&self, tolerance: f64) -> Diagnosis {
        if self.level != Level::Ok {
            return Diagnosis::unjudged(self.level);
        }
        let v: Vec<IndicatorLevel> = self
            .indicators
            .iter()
            .map(|i| IndicatorLevel {
                order: i.order,
                suspect: i.suspect,
                level: i.announced,
            })
            .collect();
        diagnose(&v, tolerance)
    }

    fn reset_runs(&mut self) {
        for i in &mut self.indicators {
            i.runs = Runs::default();
        }
    }

    fn reset_calibrated_runs(&mut self) {
        for i in self.indicators.iter_mut().filter(|i| !i.given) {
            i.runs = Runs::default();
        }
    }

    /// Adds an indicator whose limits come with each value instead of from the
    /// calibration (the efficiency indicator, `monitor::efficiency`): it is judged by
    /// [`Self::judge_given`] after each block, with the same delays, hysteresis and
    /// latching, shows in the status and the diagnosis (order 0: it shares no order)
    /// and can be acknowledged. Its value is not read from [`BlockInput::values`].
    pub fn add_given_indicator(&mut self, name: impl Into<String>, suspect: &'static str) {
        self.indicators.push(IndicatorState {
            name: name.into(),
            order: 0.0,
            suspect,
            live: Level::Ok,
            announced: Level::Ok,
            runs: Runs::default(),
            value: f64::NAN,
            limits: None,
            since_ns: None,
            given: true,
        });
    }

    /// Judges an indicator added by [`Self::add_given_indicator`] for the block just
    /// processed, against `limits`; appends its transition, if any, to `out`. Nothing is
    /// judged when that block was not (bad quality, machine `not_ok` or `inactive`), nor
    /// for a non-finite value: both break the runs, like an unjudged block. Returns
    /// false for a name that is not a given indicator.
    pub fn judge_given(
        &mut self,
        indicator: &str,
        value: f64,
        limits: Thresholds,
        out: &mut Vec<Transition>,
    ) -> bool {
        let Some(k) = self
            .indicators
            .iter()
            .position(|i| i.given && i.name == indicator)
        else {
            return false;
        };
        let active = self.active;
        let cfg = self.cfg;
        let ind = &mut self.indicators[k];
        ind.limits = Some(limits);
        if !(active && value.is_finite()) {
            ind.runs = Runs::default();
            return true;
        }
        ind.value = value;
        let live = ind.judge(value, limits, &cfg);
        let next = if cfg.latching {
            live.max(ind.announced)
        } else {
            live
        };
        if next != ind.announced {
            let previous = ind.announced;
            ind.announced = next;
            let time_ns = self.last_time_ns;
            ind.since_ns = Some(time_ns);
            out.push(self.indicator_transition(k, previous, time_ns));
        }
        true
    }

    fn set_machine_level(&mut self, level: Level, time_ns: i64, out: &mut Vec<Transition>) {
        if level == self.level {
            return;
        }
        let previous = self.level;
        self.level = level;
        if level != Level::NotOk {
            self.good_run = 0;
        }
        let p = self.last.point;
        out.push(Transition {
            machine: self.machine.clone(),
            indicator: MACHINE.to_owned(),
            order: 0.0,
            suspect: "",
            level,
            previous_level: previous,
            value: 0.0,
            alert: 0.0,
            danger: 0.0,
            speed_hz: p.speed_hz,
            torque_nm: p.torque_nm,
            block_start_ns: self.last.start_ns,
            block_end_ns: self.last.end_ns,
            calibration_id: self.calibration_id.clone().unwrap_or_default(),
            time_ns,
            reason: if level == Level::NotOk {
                self.reason
            } else {
                None
            },
        });
    }

    fn indicator_transition(&self, k: usize, previous: Level, time_ns: i64) -> Transition {
        let i = &self.indicators[k];
        let p = self.last.point;
        Transition {
            machine: self.machine.clone(),
            indicator: i.name.clone(),
            order: i.order,
            suspect: i.suspect,
            level: i.announced,
            previous_level: previous,
            value: i.value,
            alert: i.limits.map_or(0.0, |t| t.alert),
            danger: i.limits.map_or(0.0, |t| t.danger),
            speed_hz: p.speed_hz,
            torque_nm: p.torque_nm,
            block_start_ns: self.last.start_ns,
            block_end_ns: self.last.end_ns,
            calibration_id: self.calibration_id.clone().unwrap_or_default(),
            time_ns,
            reason: None,
        }
    }
}
