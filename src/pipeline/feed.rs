//! Sample sources cut into sensor batches: the streaming simulator or a [`Recording`],
//! block by block, and the [`Batcher`] that turns a block into the batches a machine's
//! sensors would send (one per accelerometer channel, the encoder or the tacho, the
//! torque), numbered and time-stamped.
//!
//! `cyclomon simulate --publish` and `cyclomon replay` put these batches on Zenoh
//! (`service::source` encodes them as protobuf); `cyclomon analyze` hands the very same
//! batches to a [`super::MachinePipeline`], so a recording analysed offline and the same
//! recording replayed into a daemon give the same blocks.
//!
//! Times: sample k of a source is at `start_ns + round(k · 1e9 / fs)`; every stream
//! numbers its batches from 0, +1 per batch. Values go out as f32 (accelerometer,
//! torque) or f64 (angles), exactly as the source produced them.
//!
//! **Tacho** ([`RecordingSource::with_tacho`]): a recording with a `tacho_v` column can
//! give its pulses instead of the encoder angle: one [`PulseBatch`] per round with
//! `sample_count` = the round's samples, the configured `pulses_per_rev` and the index
//! of each rising edge relative to the round's first sample, strictly increasing. Edges
//! are found by the streaming [`PulseDetector`](crate::dsp::tacho::PulseDetector) run
//! over the whole recording once, with the level and hysteresis `cyclomon analyze` used
//! to use (middle and 20 % of the signal's range, [`pulse_times`]); an edge's index is
//! the sample nearest its interpolated level crossing. Detecting over the whole
//! recording (rather than round by round) puts an edge whose crossing falls in one round
//! but is only confirmed in the next into the round of its crossing, so no index is ever
//! shifted by the batching. Looping gives the same edges in every pass (an edge across
//! the seam, low at the end and high at the start, is missed).

use std::borrow::Borrow;

use super::event::{AngleBatch, BatchHeader, PulseBatch, SampleBatch, SensorEvent};
use crate::dsp::tacho::pulse_times;
use crate::io::recording::Recording;
use crate::model::simulator::Simulator;
use crate::model::torque::TorqueModel;

/// Default length of a batch [s] (what a DAQ typically sends; `replay --batch-s`).
pub const DEFAULT_BATCH_S: f64 = 0.1;

/// Most tacho pulses per revolution accepted (as `machines.*.tacho_ppr` of the daemon).
pub const MAX_TACHO_PPR: u32 = 10_000;

/// Why a source cannot give batches.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeedError {
    /// A setting out of range (exit 64).
    #[error("{what} {value}: {allowed}")]
    Config {
        what: &'static str,
        value: String,
        allowed: String,
    },
    /// The recording cannot be fed (exit 65).
    #[error("the recording cannot be published: {0}")]
    Recording(String),
}

impl crate::error::Classify for FeedError {
    fn exit_code(&self) -> crate::error::ExitCode {
        match self {
            Self::Config { .. } => crate::error::ExitCode::Usage,
            Self::Recording(_) => crate::error::ExitCode::DataErr,
        }
    }
}

/// One block of samples on a shared time base.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    /// One vector per accelerometer channel [m/s² or model units].
    pub accel: Vec<Vec<f64>>,
    /// Input-shaft angle [rad].
    pub angle_rad: Option<Vec<f64>>,
    /// Input torque [N·m].
    pub torque_nm: Option<Vec<f64>>,
    /// Tacho rising edges in this block.
    pub pulses: Option<Pulses>,
}

/// Tacho rising edges of one block.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pulses {
    /// Pulses per input revolution, > 0.
    pub pulses_per_rev: u32,
    /// Sample index of each rising edge relative to the block's first sample, strictly
    /// increasing, below the block's length.
    pub index: Vec<u32>,
}

impl Block {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.accel.first().map_or(0, Vec::len)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Something that yields samples block by block (runs on a blocking thread).
pub trait SampleSource: Send + 'static {
    /// Sample rate [Hz].
    fn sample_rate_hz(&self) -> f64;
    /// Number of accelerometer channels of every block.
    fn accel_channels(&self) -> usize;
    /// The next at most `n` samples; `None` once the source has ended.
    fn next_block(&mut self, n: usize) -> Option<Block>;
    /// Samples still to come (`None`: without end).
    fn remaining(&self) -> Option<u64>;
}

/// The streaming simulator, one accelerometer channel, angle and torque: constant, or
/// from a [`TorqueModel`] (rising friction).
#[derive(Debug)]
pub struct SimSource {
    sim: Simulator,
    left: Option<u64>,
    torque: Option<TorqueModel>,
}

impl SimSource {
    /// `limit`: samples to produce (`None`: without end).
    pub fn new(sim: Simulator, limit: Option<u64>) -> Self {
        Self {
            sim,
            left: limit,
            torque: None,
        }
    }

    /// The torque from `model` at each sample's shaft angle instead of the constant.
    pub fn with_torque(mut self, model: TorqueModel) -> Self {
        self.torque = Some(model);
        self
    }
}

impl SampleSource for SimSource {
    fn sample_rate_hz(&self) -> f64 {
        self.sim.fs_hz()
    }
    fn accel_channels(&self) -> usize {
        1
    }
    fn next_block(&mut self, n: usize) -> Option<Block> {
        let n = match self.left {
            Some(left) => n.min(usize::try_from(left).unwrap_or(usize::MAX)),
            None => n,
        };
        if n == 0 {
            return None;
        }
        let mut accel = vec![0.0; n];
        let mut angle = vec![0.0; n];
        self.sim.next_batch(n, &mut accel, &mut angle);
        if let Some(left) = &mut self.left {
            *left -= n as u64;
        }
        let torque = match self.torque.as_mut() {
            Some(m) => {
                let mut t = Vec::with_capacity(n);
                m.fill(&angle, &mut t);
                t
            }
            None => vec![self.sim.torque_nm(); n],
        };
        Some(Block {
            accel: vec![accel],
            angle_rad: Some(angle),
            torque_nm: Some(torque),
            pulses: None,
        })
    }
    fn remaining(&self) -> Option<u64> {
        self.left
    }
}

/// A recording, once or in a loop (the sample index, and so time, goes on across loops).
/// It owns the recording, or borrows it (`RecordingSource<&Recording>`: `cyclomon
/// analyze` reads the columns on other threads while the pipeline runs, without a copy).
#[derive(Debug)]
pub struct RecordingSource<R: Borrow<Recording> = Recording> {
    rec: R,
    pos: usize,
    looping: bool,
    /// With [`RecordingSource::with_tacho`]: pulses per revolution and the sample index of
    /// every rising edge of the recording, strictly increasing.
    tacho: Option<(u32, Vec<usize>)>,
}

impl<R: Borrow<Recording>> RecordingSource<R> {
    /// Refuses an empty recording, one without a usable sample rate or with ragged channels.
    pub fn new(owned_or_borrowed: R, looping: bool) -> Result<Self, FeedError> {
        let rec = owned_or_borrowed.borrow();
        let n = rec.len();
        if n == 0 {
            return Err(FeedError::Recording("it holds no sample".into()));
        }
        if !(rec.sample_rate_hz.is_finite() && rec.sample_rate_hz > 0.0) {
            return Err(FeedError::Recording(format!(
                "sample rate {} Hz: must be > 0",
                rec.sample_rate_hz
            )));
        }
        let ragged = rec.accel.iter().any(|c| c.values.len() != n)
            || rec.angle_rad.as_ref().is_some_and(|v| v.len() != n)
            || rec.tacho_v.as_ref().is_some_and(|v| v.len() != n)
            || rec.torque_nm.as_ref().is_some_and(|v| v.len() != n);
        if ragged {
            return Err(FeedError::Recording("its channels differ in length".into()));
        }
        Ok(Self {
            rec: owned_or_borrowed,
            pos: 0,
            looping,
            tacho: None,
        })
    }

    /// Publishes the tacho's rising edges (`PulseBatch`, `pulses_per_rev` as given) instead
    /// of the encoder angle. Refuses a recording without `tacho_v` and a count outside
    /// 1..=[`MAX_TACHO_PPR`] (both usage errors, exit 64).
    pub fn with_tacho(mut self, pulses_per_rev: u32) -> Result<Self, FeedError> {
        if !(1..=MAX_TACHO_PPR).contains(&pulses_per_rev) {
            return Err(FeedError::Config {
                what: "--tacho-ppr",
                value: pulses_per_rev.to_string(),
                allowed: format!("allowed 1 to {MAX_TACHO_PPR} pulses per revolution"),
            });
        }
        let Some(tacho) = self.rec.borrow().tacho_v.as_deref() else {
            return Err(FeedError::Config {
                what: "--tacho-ppr",
                value: pulses_per_rev.to_string(),
                allowed: "the recording has no tacho_v column (CSV) or tacho channel (WAV)".into(),
            });
        };
        // At fs = 1 Hz and t0 = 0 the pulse times are the fractional sample indices.
        let mut index: Vec<usize> = Vec::new();
        for c in pulse_times(tacho, 1.0, 0.0, None, None) {
            let i = c.round();
            if !(i >= 0.0 && i < tacho.len() as f64) {
                continue;
            }
            let i = i as usize;
            if index.last().is_none_or(|&last| i > last) {
                index.push(i);
            }
        }
        self.tacho = Some((pulses_per_rev, index));
        Ok(self)
    }

    /// Rising edges found in one pass over the recording (`None` without a tacho).
    pub fn pulse_count(&self) -> Option<usize> {
        self.tacho.as_ref().map(|(_, idx)| idx.len())
    }

    /// The recording's accelerometer channel names (empty for the single `accel_m_s2`).
    pub fn channel_names(&self) -> Vec<String> {
        self.rec
            .borrow()
            .accel
            .iter()
            .map(|c| c.name.clone())
            .collect()
    }
}

impl<R: Borrow<Recording> + Send + 'static> SampleSource for RecordingSource<R> {
    fn sample_rate_hz(&self) -> f64 {
        self.rec.borrow().sample_rate_hz
    }
    fn accel_channels(&self) -> usize {
        self.rec.borrow().accel.len()
    }
    fn remaining(&self) -> Option<u64> {
        (!self.looping).then(|| self.rec.borrow().len().saturating_sub(self.pos) as u64)
    }
    fn next_block(&mut self, n: usize) -> Option<Block> {
        self.read_block(n)
    }
}

impl<R: Borrow<Recording>> RecordingSource<R> {
    /// [`SampleSource::next_block`], also for a borrowed recording.
    pub fn read_block(&mut self, n: usize) -> Option<Block> {
        let rec = self.rec.borrow();
        let len = rec.len();
        if self.pos >= len {
            if !self.looping {
                return None;
            }
            self.pos = 0;
        }
        let end = self.pos.saturating_add(n.max(1)).min(len);
        let r = self.pos..end;
        self.pos = end;
        let pulses = self.tacho.as_ref().map(|(ppr, all)| {
            let from = all.partition_point(|&i| i < r.start);
            let to = all.partition_point(|&i| i < r.end);
            Pulses {
                pulses_per_rev: *ppr,
                index: all[from..to]
                    .iter()
                    .map(|&i| u32::try_from(i - r.start).unwrap_or(u32::MAX))
                    .collect(),
            }
        });
        // A tacho replaces the encoder: a tacho machine takes no encoder stream.
        let angle_rad = if pulses.is_some() {
            None
        } else {
            rec.angle_rad.as_ref().map(|v| v[r.clone()].to_vec())
        };
        Some(Block {
            accel: rec
                .accel
                .iter()
                .map(|c| c.values[r.clone()].to_vec())
                .collect(),
            angle_rad,
            torque_nm: rec.torque_nm.as_ref().map(|v| v[r.clone()].to_vec()),
            pulses,
        })
    }
}

/// Sensor ids and time base of the batches a [`Batcher`] makes.
#[derive(Debug, Clone)]
pub struct Batcher {
    /// `{prefix}-accel-{channel}` per channel.
    accel_ids: Vec<String>,
    sensor_prefix: String,
    /// Give the torque as a stream too.
    torque: bool,
    fs: f64,
    start_ns: i64,
}

impl Batcher {
    /// Batches of channels named `accel_channels` (in the source's order) sampled at `fs`,
    /// sample 0 at `start_ns`; sensor ids start with `sensor_prefix`.
    pub fn new(
        accel_channels: &[String],
        sensor_prefix: &str,
        torque: bool,
        fs: f64,
        start_ns: i64,
    ) -> Self {
        Self {
            accel_ids: accel_channels
                .iter()
                .map(|c| format!("{sensor_prefix}-accel-{c}"))
                .collect(),
            sensor_prefix: sensor_prefix.to_string(),
            torque,
            fs,
            start_ns,
        }
    }

    /// Moves every later stamp back by `ns` (a time jump, seen as such by the daemon).
    pub fn shift_back(&mut self, ns: i64) {
        self.start_ns = self.start_ns.saturating_sub(ns);
    }

    /// Time of sample `index` [ns].
    pub fn sample_ns(&self, index: u64) -> i64 {
        let offset = (index as f64 * 1e9 / self.fs).round();
        let offset = if offset < i64::MAX as f64 {
            offset as i64
        } else {
            i64::MAX
        };
        self.start_ns.saturating_add(offset)
    }

    /// The batches of round `sequence`, whose first sample has index `index`: one per
    /// accelerometer channel, then the encoder or the tacho, then the torque (if asked).
    pub fn batches(&self, sequence: u64, index: u64, block: &Block) -> Vec<SensorEvent> {
        self.make_batches(sequence, index, block, block.angle_rad.clone())
    }

    /// [`Self::batches`] of a block given away: its angle column becomes the encoder's
    /// batch as it is, uncopied (`cyclomon analyze`'s feed).
    pub fn into_batches(&self, sequence: u64, index: u64, mut block: Block) -> Vec<SensorEvent> {
        let angle = block.angle_rad.take();
        self.make_batches(sequence, index, &block, angle)
    }

    fn make_batches(
        &self,
        sequence: u64,
        index: u64,
        block: &Block,
        angle: Option<Vec<f64>>,
    ) -> Vec<SensorEvent> {
        let header = |sensor_id: String| BatchHeader {
            sensor_id,
            sequence,
            first_sample_ns: self.sample_ns(index),
            sample_rate_hz: self.fs,
        };
        let mut out = Vec::with_capacity(self.accel_ids.len() + 2);
        for (channel, (id, values)) in self.accel_ids.iter().zip(&block.accel).enumerate() {
            out.push(SensorEvent::Accel {
                channel,
                batch: SampleBatch {
                    header: header(id.clone()),
                    values: values.iter().map(|&v| v as f32).collect(),
                },
            });
        }
        if let Some(angle_rad) = angle {
            out.push(SensorEvent::Angle(AngleBatch {
                header: header(format!("{}-encoder", self.sensor_prefix)),
                angle_rad,
            }));
        }
        if let Some(p) = &block.pulses {
            out.push(SensorEvent::Pulses(PulseBatch {
                header: header(format!("{}-tacho", self.sensor_prefix)),
                sample_count: u32::try_from(block.len()).unwrap_or(u32::MAX),
                pulses_per_rev: p.pulses_per_rev,
                pulse_sample_index: p.index.clone(),
            }));
        }
        if self.torque
            && let Some(torque) = &block.torque_nm
        {
            out.push(SensorEvent::Torque(SampleBatch {
                header: header(format!("{}-torque", self.sensor_prefix)),
                values: torque.iter().map(|&v| v as f32).collect(),
            }));
        }
        out
    }
}
