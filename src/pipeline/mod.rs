//! The per-machine pipeline: sensor batches in, judged blocks and complete alarm records
//! out. This is the one place where a block is judged, for the daemon and for `cyclomon
//! analyze` alike.
//!
//! ```text
//! SensorEvent (accel, encoder | tacho, torque, gap)
//!   → MachinePipeline: streams aligned by time → order analysis per channel (dsp)
//!                      → indicators → MachineMonitor (thresholds, calibration, alarm state)
//!   → Outbox: AlarmRecord*, BlockRecord*, calibration jobs, notes
//! ```
//!
//! | module | what it holds |
//! |---|---|
//! | [`event`] | sensor batches as the core sees them (no protobuf), stream ids, gaps |
//! | [`settings`] | the validated analysis / threshold / alarm sections and the machine; [`PipelineSettings`] |
//! | [`machine`] | [`MachinePipeline`]: one machine, synchronous |
//! | [`record`] | what comes out: [`AlarmRecord`], [`BlockRecord`], [`StatusRecord`] |
//! | [`feed`] | the simulator or a recording cut into the batches sensors would send |
//! | [`offline`] | a whole recording through a pipeline (`analyze`, `calibrate`) |
//! | [`calibrate`] | healthy blocks → a calibration file: the one builder of `calibrate` and the daemon's commissioning |
//! | [`tacholess`] | a tacholess machine's angle, estimated window by window from its accelerometer |
//! | [`localisation`] | a whole recording's synchronous averages per fault family and the located part (`analyze`) |
//! | [`power`] | the measured diagnostic power: simulated faulty and healthy runs judged, counted (docs/diagnostic-power.md) |
//!
//! Plain synchronous Rust: no I/O, no clock (the caller passes `now_ns`), no async. The
//! daemon (`service`) runs one pipeline per machine on a worker thread and converts what
//! comes out to protobuf and JSON; `analyze` runs one on a file's batches.

pub mod calibrate;
pub mod event;
pub mod feed;
pub mod localisation;
pub mod machine;
pub mod offline;
pub mod power;
pub mod record;
pub mod settings;
pub mod tacholess;

pub use event::{
    AngleBatch, BatchHeader, GapCause, PulseBatch, SampleBatch, SensorEvent, StreamId,
};
pub use machine::{MachinePipeline, Outbox};
pub use record::{
    AckRecord, AlarmRecord, BlockRecord, IndicatorRecord, IndicatorStatusRecord,
    LocalisationStatusRecord, LocationRecord, ScaleState, StatusRecord, TacholessStatusRecord,
};
pub use settings::{
    AlarmSettings, AnalysisSettings, AngleSource, MachineSettings, PipelineSettings,
    ThresholdSettings, TorqueSource,
};
