//! What a machine's pipeline hands out: judged blocks, complete alarm records and the
//! machine's status, on plain domain types.
//!
//! Each record carries everything its consumers need, so that the service only
//! converts (`service::convert`: protobuf and JSON) and publishes, and `cyclomon
//! analyze` prints the same numbers: an [`AlarmRecord`] names its suspects, whether it
//! latched, the operating-point bin, the amplitude scale and the calibration it was
//! judged against; a [`BlockRecord`] holds every indicator as judged, with the limits in
//! force and the level.
//!
//! Units: times in ns on the pipeline's clock (ns since the Unix epoch in the daemon),
//! speeds in Hz of the input shaft (negative for reversal), torques in N·m, amplitudes
//! RMS in the calibration's scale.

use crate::monitor::calibration::{CalibrationState, ScaleMode};
use crate::monitor::diagnosis::{Evidence, Finding};
use crate::monitor::efficiency::EfficiencyEstimate;
use crate::monitor::{Level, NotOkReason};
use crate::pipeline::tacholess::TacholessStatus;

/// The scale that amplitudes and limits are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScaleState {
    /// The model's own units (simulated streams, the demo).
    ModelUnits,
    /// A scale read from a calibration file.
    CalibrationFile,
    /// Being learned from the first healthy blocks: not yet judged in the sensor's unit.
    Learning,
    /// Learned from healthy blocks.
    Learned,
}

impl ScaleState {
    /// The scale of a machine configured with `mode` whose calibration is in `state`.
    pub fn of(mode: &ScaleMode, state: Option<CalibrationState>) -> Self {
        match (mode, state) {
            (ScaleMode::ModelUnits, _) => Self::ModelUnits,
            (ScaleMode::File { .. }, _) => Self::CalibrationFile,
            (ScaleMode::Learned { .. }, Some(CalibrationState::Ready)) => Self::Learned,
            (ScaleMode::Learned { .. }, _) => Self::Learning,
        }
    }

    /// The name used in JSON outputs.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::ModelUnits => "model_units",
            Self::CalibrationFile => "calibration_file",
            Self::Learning => "learning",
            Self::Learned => "learned",
        }
    }
}

/// One level transition of an indicator (or of the machine), complete.
#[derive(Debug, Clone, PartialEq)]
pub struct AlarmRecord {
    pub machine: String,
    /// The indicator's name, or `machine` for a machine-level change.
    pub indicator: String,
    /// Events per input revolution (0 for the machine).
    pub order: f64,
    /// Every component whose order coincides with the indicator's, ranked (empty for the machine).
    pub suspects: Vec<String>,
    pub level: Level,
    pub previous_level: Level,
    /// The indicator's value in the block (0 for the machine).
    pub value: f64,
    pub alert: f64,
    pub danger: f64,
    pub speed_hz: f64,
    pub torque_nm: f64,
    /// The operating-point bin's label (empty if none).
    pub operating_point: String,
    pub block_start_ns: i64,
    pub block_end_ns: i64,
    /// The calibration the value was judged against (empty if none yet).
    pub calibration_id: String,
    pub scale: ScaleState,
    /// When it was judged [ns, the caller's clock].
    pub time_ns: i64,
    /// Why, for a machine entering `not_ok`.
    pub reason: Option<NotOkReason>,
    /// Per machine, +1 per alarm.
    pub alarm_sequence: u64,
    /// A raised level that stays until acknowledged.
    pub latched: bool,
    /// Set when an acknowledgement made this record (see [`AckRecord`]).
    pub acknowledgement: Option<AckRecord>,
    /// A component alarm: the indicators that rose, by how much over their limits
    /// (empty on a fall and for the machine).
    pub evidence: Vec<Evidence>,
    /// A component alarm: the first suspect's score [dB over its alert limit]; NaN otherwise.
    pub score: f64,
    /// Why several suspects remain (empty with one).
    pub explanation: String,
    /// A rising component alarm: per suspect that is a pin, lobe or roller, in the
    /// suspects' order, the part the machine's synchronous averages locate under that
    /// family's hypothesis, where the test is significant (docs/localisation.md, "In
    /// the daemon").
    pub locations: Vec<LocationRecord>,
}

/// Which part a component alarm points at: the machine's synchronous averages of the
/// family's period against the bin's healthy reference ([`crate::pipeline::localisation`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LocationRecord {
    /// `housing_pin`, `disc_lobe` or `output_roller`.
    pub family: String,
    /// 1-based index of the part (pin, lobe or roller), counted from the reference of
    /// docs/localisation.md and moved by the machine's `pin_offset_deg`.
    pub index: u32,
    /// Every part that the angle domain cannot tell from it (the index alone when unique).
    pub candidates: Vec<u32>,
    /// The measured impact angle [deg of input] within the family's period.
    pub angle_deg: f64,
    /// (best − median)/(second − median) of the candidates' scores.
    pub confidence: f64,
    /// The located part's statistic and its limit at the false-alarm rate.
    pub statistic: f64,
    pub limit: f64,
    pub false_alarm: f64,
    /// Periods averaged, and the period [revolutions].
    pub averages: u64,
    pub period_revs: usize,
    /// What the average was compared with: `reference` (the bin's healthy average) or
    /// `revolution_part` (its own once-per-revolution part).
    pub healthy: String,
}

/// What an acknowledgement did, on the records it made: the acknowledgement event itself
/// (indicator `machine`, `cleared` the indicators whose latch fell) and each fall it caused
/// (`cleared` empty).
#[derive(Debug, Clone, PartialEq)]
pub struct AckRecord {
    /// Who acknowledged (free text, as the acknowledgement named it).
    pub operator: String,
    /// On the event: the indicators cleared; empty on the falls.
    pub cleared: Vec<String>,
}

/// One indicator of a judged block.
#[derive(Debug, Clone, PartialEq)]
pub struct IndicatorRecord {
    pub name: String,
    pub family: String,
    pub order: f64,
    /// The channel whose value was judged (the largest).
    pub channel: String,
    pub value: f64,
    /// The limits in force (NaN before the block's calibration is available).
    pub alert: f64,
    pub danger: f64,
    /// The level the alarm state holds after this block.
    pub level: Level,
}

/// A finished machine block, as published (`IndicatorSet`, `OrderSpectrum`, metrics)
/// and as `analyze --json` prints it.
#[derive(Debug, Clone)]
pub struct BlockRecord {
    /// Machine blocks since start.
    pub sequence: u64,
    /// Time of the first sample the pipeline received since it started [ns]: the origin
    /// that block times are counted from in `analyze` and `watch --indicators`.
    pub origin_ns: i64,
    pub block_start_ns: i64,
    pub block_end_ns: i64,
    /// Revolutions in the block (R).
    pub revolutions: f64,
    /// Signed mean speed [Hz].
    pub speed_hz: f64,
    pub torque_nm: f64,
    pub order_resolution: f64,
    /// Operating-point bin label, empty when not judged.
    pub operating_point: String,
    pub calibration_id: String,
    /// The indicators as judged: value of the worst channel, limits in force, level.
    pub indicators: Vec<IndicatorRecord>,
    /// Averaged RMS order spectrum of every channel in the block: (channel name, spectrum).
    pub spectra: Vec<(String, Vec<f64>)>,
    /// Each channel's own RMS order spectrum of this block, unaveraged (only with
    /// `keep_block_spectra`).
    pub block_spectra: Vec<(String, Vec<f64>)>,
    /// Each channel's own envelope order spectrum of the block, when `block_spectra`
    /// is kept (empty for a block whose resonance band did not fit).
    pub block_envelopes: Vec<(String, Vec<f64>)>,
    /// Lowest and highest speed within the block [Hz, unsigned].
    pub speed_min_hz: f64,
    pub speed_max_hz: f64,
    /// Time at standstill within the block, skipped [s].
    pub standstill_s: f64,
    /// Reversals of the direction within the block.
    pub reversals: u32,
    /// Data-quality problem of the block, if any.
    pub quality: Option<NotOkReason>,
    /// Duration of the block [s].
    pub duration_s: f64,
    /// The block's efficiency, for a machine with efficiency monitoring (its indicator,
    /// the drop in points, is also in `indicators`).
    pub efficiency: Option<EfficiencyEstimate>,
}

/// One indicator in a [`StatusRecord`].
#[derive(Debug, Clone, PartialEq)]
pub struct IndicatorStatusRecord {
    pub indicator: String,
    pub order: f64,
    pub suspects: Vec<String>,
    /// The level shown: the machine's while it is `not_ok` or `inactive`.
    pub level: Level,
    /// The indicator's own (announced, held) condition level, also while the machine is
    /// `not_ok` or `inactive`.
    pub held: Level,
    pub value: f64,
    pub alert: f64,
    pub danger: f64,
    /// Since when the level holds [ns], `None` if never raised.
    pub since_ns: Option<i64>,
    pub latched: bool,
}

/// The machine's state now.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusRecord {
    pub machine: String,
    /// `not_ok` / `inactive` as the machine, else the worst condition level of its indicators.
    pub level: Level,
    pub reason: Option<NotOkReason>,
    pub speed_hz: f64,
    pub torque_nm: f64,
    pub operating_point: String,
    pub last_block_end_ns: i64,
    pub blocks_processed: u64,
    pub calibration_id: String,
    pub scale: ScaleState,
    pub indicators: Vec<IndicatorStatusRecord>,
    /// The component alarms now raised, worst first (docs/alarms.md).
    pub findings: Vec<Finding>,
    /// What this configuration cannot judge (unresolved families, a resonance band
    /// outside the spectrum or the sample rate, a calibration file without the family
    /// indicators), one sentence each.
    pub warnings: Vec<String>,
    /// A tacholess machine's estimator (`None` for an encoder or tacho machine).
    pub tacholess: Option<TacholessStatusRecord>,
    /// The localisation's averages and last outcomes (`None` for a tacholess machine).
    pub localisation: Option<LocalisationStatusRecord>,
}

/// A machine's localisation in its status.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalisationStatusRecord {
    /// The current bin's healthy reference: revolutions learned, and wanted.
    pub reference_revolutions: u64,
    pub reference_needed: u64,
    /// Revolutions in the recent window.
    pub recent_revolutions: u64,
    /// Per family tested at an alarm's rise, the last outcome.
    pub families: Vec<(String, crate::pipeline::localisation::LocateOutcome)>,
}

/// A tacholess machine's estimator in its status: the configuration and how it does.
#[derive(Debug, Clone, PartialEq)]
pub struct TacholessStatusRecord {
    pub settings: crate::dsp::tacholess::TacholessSettings,
    /// The accelerometer channel whose line is tracked.
    pub channel: String,
    pub status: TacholessStatus,
}
