//! The monitor: from indicator values to alarms (docs/reference.md §4, §6, §7).
//!
//! Pure, synchronous decision logic between the order spectrum and the alarm
//! publisher; no I/O, no clock, no async. The service wires it up per machine:
//!
//! ```text
//! block → quality::check_block ──────────────────────────┐
//!       → OperatingPoint → BinTracker → CalibrationCache ─┤ (Start(job) → worker → complete)
//!       → indicator values (RMS at the characteristic orders)
//!                                                          └→ MachineAlarms::process_block → Transition*
//! ```
//!
//! | module | what it holds |
//! |---|---|
//! | [`level`] | `Level::{Ok, Alert, Danger, NotOk, Inactive}`, urgency ordering, metric values |
//! | [`threshold`] | factors (ratio or amplitude dB), validated `danger > alert > 1`, `Thresholds` per indicator |
//! | [`operating_point`] | speed × torque (× swing class) bins centred on band multiples, reversal apart, a tracker with hysteresis |
//! | [`calibration`] | the per-bin cache of model baselines; jobs run off the ingestion path; learned scale |
//! | [`calibration_file`] | limits per bin from healthy recordings (`cyclomon calibrate`), the file format |
//! | [`learning`] | commissioning in the daemon: healthy blocks per bin, progress, when it is done |
//! | [`healthy_stats`] | log-normal fit of healthy block values, effective n, t and Clopper–Pearson |
//! | [`alarm`] | the state machine: on/off delays, hysteresis, latching, `not_ok`, `inactive`, transitions, status |
//! | [`quality`] | NaN/Inf, clipping, flat line, stalled or missing encoder |
//! | [`diagnosis`] | worst level and suspects, naming every family on a shared order |
//! | [`localise`] | which pin, lobe or roller: a synchronous-average residual's impact angles matched to each part's events |
//! | [`efficiency`] | the running efficiency per block from the torques, against the model's η (the `efficiency` indicator) |
//! | [`model_baseline`] | the healthy model at a block's speed or along its speed trace, analysed by the shared dsp chain |
//! | [`motion`] | a block's speed spread and trace, the swing classes of the bins, where a calibration's model runs |
//! | [`machine`] | the three wired together per machine, as the daemon and `analyze` use them |
//!
//! Conventions: indicator values and thresholds are RMS amplitudes (a sinusoid of
//! peak A shows A/√2) in the calibration's scale (model units unless a scale is
//! learned or read); orders are events per input revolution; speeds in Hz (rev/s)
//! of the input shaft, negative for reversal; torques in N·m; times in ns since
//! the Unix epoch, supplied by the caller.
//!
//! The paper (Eq. 5–10 for the orders, §2 for the model that makes the baselines) has
//! nothing on alarms; the departures from it that matter here are those of the
//! orders (model-spec §8.2–8.5): the corrected lobe and roller orders coincide at
//! 30/29, hence the shared-order rule of [`diagnosis`].

pub mod alarm;
pub mod calibration;
pub mod calibration_file;
pub mod diagnosis;
pub mod efficiency;
pub mod error;
pub mod healthy_stats;
pub mod learning;
pub mod level;
pub mod localise;
pub mod machine;
pub mod model_baseline;
pub mod motion;
pub mod operating_point;
pub mod quality;
pub mod threshold;

pub use alarm::{
    AlarmConfig, BlockInput, Hysteresis, MachineAlarms, MachineStatus, SpeedWindow, Transition,
};
pub use calibration::{
    BaselineSource, CacheConfig, Calibration, CalibrationCache, CalibrationJob, CalibrationOutcome,
    CalibrationState, LimitSource, Lookup, ScaleMode, ScaleSource,
};
pub use calibration_file::{CalibrationFile, CalibrationFileError};
pub use diagnosis::{Diagnosis, diagnose};
pub use error::{CalibrationError, SettingsError};
pub use level::Level;
pub use machine::MachineMonitor;
pub use model_baseline::ModelBaseline;
pub use motion::{BlockMotion, ModelRun, SpeedTrace, SwingSpec};
pub use operating_point::{BinKey, BinSpec, BinTracker, OperatingPoint};
pub use quality::{NotOkReason, QualityConfig, QualityVerdict};
pub use threshold::{Factor, FactorRepr, ThresholdFactors, ThresholdSet, Thresholds};
