//! Sensor batches as the pipeline sees them, and the events of one machine's stream.
//!
//! These are the core's own types: the daemon's ingest decodes protobuf at the edge
//! (`proto/cyclomon/v1/sensor.proto`), checks it and turns it into these; `cyclomon
//! analyze` cuts a recording into the same batches ([`super::feed`]). Nothing here knows
//! of protobuf, Zenoh or a clock.
//!
//! Units: times in ns since the Unix epoch (or since any origin the caller keeps
//! consistent: `analyze` counts from the recording's first sample), sample rates in Hz,
//! accelerations in m/s² (model units for simulated data), angles in rad, torques in N·m.

/// What every batch says of itself.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BatchHeader {
    /// The sensor's own id (for logs; not used to route).
    pub sensor_id: String,
    /// Per stream, +1 per batch.
    pub sequence: u64,
    /// Time of the first sample [ns].
    pub first_sample_ns: i64,
    /// [Hz], finite and > 0 once checked.
    pub sample_rate_hz: f64,
}

/// Uniformly sampled values: an accelerometer channel or the torque.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SampleBatch {
    pub header: BatchHeader,
    pub values: Vec<f32>,
}

/// Encoder angles [rad], wrapped or continuous, one per sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AngleBatch {
    pub header: BatchHeader,
    pub angle_rad: Vec<f64>,
}

/// Tacho pulses of `sample_count` samples: the index of each rising edge relative to
/// the batch's first sample, strictly increasing and below `sample_count`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PulseBatch {
    pub header: BatchHeader,
    pub sample_count: u32,
    pub pulses_per_rev: u32,
    pub pulse_sample_index: Vec<u32>,
}

/// One stream of a machine; `Accel(i)` is `accel_channels[i]` of its
/// [`super::MachineSettings`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StreamId {
    Accel(usize),
    Encoder,
    Tacho,
    Torque,
}

/// Why a gap was signalled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GapCause {
    /// Sequence numbers jumped forward (`lost` batches never arrived).
    Sequence { lost: u64 },
    /// The sensor restarted its sequence numbering (numbers went back, time went on).
    Restart,
    /// The first-sample time does not follow the previous batch (`offset_ns` = actual − expected).
    TimeJump { offset_ns: i64 },
    /// Batches of this stream were dropped on the way because a queue was full.
    QueueFull { dropped: u64 },
}

/// What a machine's pipeline receives, in arrival order.
#[derive(Debug, Clone, PartialEq)]
pub enum SensorEvent {
    /// An accelerometer batch of channel `accel_channels[channel]`.
    Accel { channel: usize, batch: SampleBatch },
    /// An encoder batch.
    Angle(AngleBatch),
    /// A tacho batch.
    Pulses(PulseBatch),
    /// A torque batch.
    Torque(SampleBatch),
    /// The stream has a hole before its next batch: reset the block in hand.
    Gap { stream: StreamId, cause: GapCause },
}

impl SensorEvent {
    /// The stream the event belongs to.
    pub fn stream(&self) -> StreamId {
        match self {
            Self::Accel { channel, .. } => StreamId::Accel(*channel),
            Self::Angle(_) => StreamId::Encoder,
            Self::Pulses(_) => StreamId::Tacho,
            Self::Torque(_) => StreamId::Torque,
            Self::Gap { stream, .. } => *stream,
        }
    }

    /// The batch header, `None` for a gap.
    pub fn header(&self) -> Option<&BatchHeader> {
        match self {
            Self::Accel { batch, .. } | Self::Torque(batch) => Some(&batch.header),
            Self::Angle(b) => Some(&b.header),
            Self::Pulses(b) => Some(&b.header),
            Self::Gap { .. } => None,
        }
    }

    /// Samples the batch spans (0 for a gap).
    pub fn len(&self) -> usize {
        match self {
            Self::Accel { batch, .. } | Self::Torque(batch) => batch.values.len(),
            Self::Angle(b) => b.angle_rad.len(),
            Self::Pulses(b) => b.sample_count as usize,
            Self::Gap { .. } => 0,
        }
    }

    /// Whether the event spans no sample (a gap, or an empty batch).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
