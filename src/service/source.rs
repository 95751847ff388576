//! Sensor sources: a stream of samples (the streaming simulator or a [`Recording`]) cut
//! into the batches of `proto/cyclomon/v1/sensor.proto` and published over Zenoh, paced at
//! real time × a rate (what `cyclomon simulate --publish` and `cyclomon replay` run).
//!
//! Per round of `batch_s` seconds (default 0.1 s, the last one may be shorter) the source
//! puts one `SampleBatch` per accelerometer channel on `{prefix}/{machine}/accel/{channel}`
//! (quantity `ACCELERATION_M_S2`, model units for simulated data), one `AngleBatch` on
//! `{prefix}/{machine}/encoder` (unwrapped input-shaft angle in rad, f64 as produced) or,
//! for a recording replayed with its tacho, one `PulseBatch` on `{prefix}/{machine}/tacho`
//! (see below) and, when asked, one `SampleBatch` on `{prefix}/{machine}/torque`
//! (quantity `TORQUE_NM`).
//! Every stream numbers its batches from 0, +1 per batch; `first_sample_ns` is the start
//! time (ns since the Unix epoch, UTC) plus `round(k · 1e9 / fs)` for the round's first
//! sample index k, so consecutive batches follow each other without a time jump. Values
//! go out as f32 (`values`) or f64 (`angle_rad`) of exactly what the source produced.
//!
//! **Pacing** ([`Pacer`]): a round is put when its last sample is due, at
//! `start + (end_index / fs) / rate` on the tokio clock, always against the start instant,
//! so waiting errors do not accumulate (no drift). [`Rate::Max`] does not wait. The samples
//! are produced on a blocking thread into a bounded channel of [`PREFETCH`] blocks, so a
//! heavy simulation never stalls the async runtime.
//!
//! **Backpressure**: unlike `session::put_protobuf` (congestion control `Drop`, right for
//! a live sensor that cannot wait), the source puts with `Block`: a simulator or a replay
//! at `--rate max` then runs at the speed the network and the subscriber take, and no
//! batch is lost on the way (the daemon's ingest queue may still drop, and counts it).
//!
//! **Tacho** ([`RecordingSource::with_tacho`]): a recording with a `tacho_v` column can
//! publish its pulses instead of the encoder angle: one `PulseBatch` per round on
//! `{prefix}/{machine}/tacho` with `sample_count` = the round's samples, the configured
//! `pulses_per_rev` and the index of each rising edge relative to the round's first sample,
//! strictly increasing (what the daemon's ingest checks). Edges are found by the streaming
//! [`PulseDetector`](crate::dsp::tacho::PulseDetector) run over the whole recording once, with
//! the level and hysteresis `cyclomon analyze` uses (middle and 20 % of the signal's range,
//! [`pulse_times`]); an edge's index is the sample nearest its interpolated level crossing.
//! Detecting over the whole recording (rather than round by round) puts an edge whose
//! crossing falls in one round but is only confirmed in the next into the round of its
//! crossing, so no index is ever shifted by the batching. Looping replays the same edges
//! in every pass (an edge across the seam, low at the end and high at the start, is missed).

use std::future::Future;
use std::time::Duration;

use prost::Message;
use tokio::time::Instant;
use zenoh::Session;
use zenoh::qos::CongestionControl;

use super::codec::protobuf_encoding;
use super::keys::Topics;
use super::proto::{AngleBatch, PulseBatch, Quantity, SampleBatch, names};
use super::session::SessionError;
use crate::dsp::tacho::pulse_times;
use crate::error::{Classify, ExitCode};
use crate::io::recording::Recording;
use crate::model::simulator::Simulator;

/// Blocks produced ahead of the publisher (the bound of the producer's channel).
pub const PREFETCH: usize = 4;

/// Default length of a batch [s].
pub const DEFAULT_BATCH_S: f64 = 0.1;

/// Longest batch accepted [s].
pub const MAX_BATCH_S: f64 = 10.0;

/// Most tacho pulses per revolution accepted (as `machines.*.tacho_ppr` of the daemon).
pub const MAX_TACHO_PPR: u32 = 10_000;

/// Why a source could not be set up or stopped publishing.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// A setting out of range (exit 64).
    #[error("{what} {value}: {allowed}")]
    Config {
        what: &'static str,
        value: String,
        allowed: String,
    },
    /// The recording cannot be published (exit 65).
    #[error("the recording cannot be published: {0}")]
    Recording(String),
    /// Nobody answered on the endpoint within the wait (exit 1).
    #[error(
        "no Zenoh peer reachable at {endpoint} within {seconds} s (is the daemon running? see --connect)"
    )]
    Unreachable { endpoint: String, seconds: f64 },
    /// A put or the session failed (exit 1).
    #[error(transparent)]
    Session(#[from] SessionError),
}

impl Classify for SourceError {
    fn exit_code(&self) -> ExitCode {
        match self {
            Self::Config { .. } => ExitCode::Usage,
            Self::Recording(_) => ExitCode::DataErr,
            Self::Unreachable { .. } => ExitCode::Runtime,
            Self::Session(e) => e.exit_code(),
        }
    }
}

/// How fast stream time runs against the wall clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rate {
    /// As fast as possible.
    Max,
    /// Stream seconds per wall-clock second (1 = real time), finite and > 0.
    Factor(f64),
}

impl std::str::FromStr for Rate {
    type Err = String;
    /// `max` or `0`: as fast as possible; a number > 0: that factor.
    fn from_str(s: &str) -> Result<Self, String> {
        let t = s.trim();
        if t.eq_ignore_ascii_case("max") {
            return Ok(Self::Max);
        }
        match t.parse::<f64>() {
            Ok(0.0) => Ok(Self::Max),
            Ok(x) if x.is_finite() && x > 0.0 && x <= 1e6 => Ok(Self::Factor(x)),
            _ => Err("allowed: max (or 0) for as fast as possible, or a factor 0 < X ≤ 1e6 (1 = real time)".into()),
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
}

/// The streaming simulator, one accelerometer channel, angle and (constant) torque.
#[derive(Debug)]
pub struct SimSource {
    sim: Simulator,
    left: Option<u64>,
}

impl SimSource {
    /// `limit`: samples to produce (`None`: without end).
    pub fn new(sim: Simulator, limit: Option<u64>) -> Self {
        Self { sim, left: limit }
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
        Some(Block {
            accel: vec![accel],
            angle_rad: Some(angle),
            torque_nm: Some(vec![self.sim.torque_nm(); n]),
            pulses: None,
        })
    }
}

/// A recording, once or in a loop (the sample index, and so time, goes on across loops).
#[derive(Debug)]
pub struct RecordingSource {
    rec: Recording,
    pos: usize,
    looping: bool,
    /// With [`RecordingSource::with_tacho`]: pulses per revolution and the sample index of
    /// every rising edge of the recording, strictly increasing.
    tacho: Option<(u32, Vec<usize>)>,
}

impl RecordingSource {
    /// Refuses an empty recording, one without a usable sample rate or with ragged channels.
    pub fn new(rec: Recording, looping: bool) -> Result<Self, SourceError> {
        let n = rec.len();
        if n == 0 {
            return Err(SourceError::Recording("it holds no sample".into()));
        }
        if !(rec.sample_rate_hz.is_finite() && rec.sample_rate_hz > 0.0) {
            return Err(SourceError::Recording(format!(
                "sample rate {} Hz: must be > 0",
                rec.sample_rate_hz
            )));
        }
        let ragged = rec.accel.iter().any(|c| c.values.len() != n)
            || rec.angle_rad.as_ref().is_some_and(|v| v.len() != n)
            || rec.tacho_v.as_ref().is_some_and(|v| v.len() != n)
            || rec.torque_nm.as_ref().is_some_and(|v| v.len() != n);
        if ragged {
            return Err(SourceError::Recording(
                "its channels differ in length".into(),
            ));
        }
        Ok(Self {
            rec,
            pos: 0,
            looping,
            tacho: None,
        })
    }

    /// Publishes the tacho's rising edges (`PulseBatch`, `pulses_per_rev` as given) instead
    /// of the encoder angle. Refuses a recording without `tacho_v` and a count outside
    /// 1..=[`MAX_TACHO_PPR`] (both usage errors, exit 64).
    pub fn with_tacho(mut self, pulses_per_rev: u32) -> Result<Self, SourceError> {
        if !(1..=MAX_TACHO_PPR).contains(&pulses_per_rev) {
            return Err(SourceError::Config {
                what: "--tacho-ppr",
                value: pulses_per_rev.to_string(),
                allowed: format!("allowed 1 to {MAX_TACHO_PPR} pulses per revolution"),
            });
        }
        let Some(tacho) = self.rec.tacho_v.as_deref() else {
            return Err(SourceError::Config {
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
        self.rec.accel.iter().map(|c| c.name.clone()).collect()
    }
}

impl SampleSource for RecordingSource {
    fn sample_rate_hz(&self) -> f64 {
        self.rec.sample_rate_hz
    }
    fn accel_channels(&self) -> usize {
        self.rec.accel.len()
    }
    fn next_block(&mut self, n: usize) -> Option<Block> {
        let len = self.rec.len();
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
            self.rec.angle_rad.as_ref().map(|v| v[r.clone()].to_vec())
        };
        Some(Block {
            accel: self
                .rec
                .accel
                .iter()
                .map(|c| c.values[r.clone()].to_vec())
                .collect(),
            angle_rad,
            torque_nm: self.rec.torque_nm.as_ref().map(|v| v[r.clone()].to_vec()),
            pulses,
        })
    }
}

/// Where and how a source publishes.
#[derive(Debug, Clone)]
pub struct StreamConfig {
    pub topics: Topics,
    pub machine: String,
    /// Key chunk of each accelerometer channel, in the source's order.
    pub accel_channels: Vec<String>,
    /// Prefix of the `sensor_id`s (`{prefix}-accel-{channel}`, `-encoder`, `-torque`).
    pub sensor_prefix: String,
    /// Batch length [s], 0 < batch_s ≤ [`MAX_BATCH_S`].
    pub batch_s: f64,
    pub rate: Rate,
    /// Time of sample 0 [ns since the Unix epoch].
    pub start_ns: i64,
    /// Put the torque too (the machine must have `torque_stream = true`).
    pub torque: bool,
}

/// Now, in ns since the Unix epoch.
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
        .unwrap_or(0)
}

/// One encoded message, ready to put.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub key: String,
    pub schema: &'static str,
    pub payload: Vec<u8>,
}

/// Cuts blocks into messages: keys, sensor ids, sequence numbers, times.
#[derive(Debug, Clone)]
pub struct Batcher {
    accel_keys: Vec<(String, String)>,
    encoder_key: String,
    tacho_key: String,
    torque_key: Option<String>,
    sensor_prefix: String,
    fs: f64,
    start_ns: i64,
}

impl Batcher {
    pub fn new(cfg: &StreamConfig, fs: f64) -> Self {
        Self {
            accel_keys: cfg
                .accel_channels
                .iter()
                .map(|c| {
                    (
                        cfg.topics.accel(&cfg.machine, c),
                        format!("{}-accel-{c}", cfg.sensor_prefix),
                    )
                })
                .collect(),
            encoder_key: cfg.topics.encoder(&cfg.machine),
            tacho_key: cfg.topics.tacho(&cfg.machine),
            torque_key: cfg.torque.then(|| cfg.topics.torque(&cfg.machine)),
            sensor_prefix: cfg.sensor_prefix.clone(),
            fs,
            start_ns: cfg.start_ns,
        }
    }

    /// Time of sample `index` [ns since the epoch].
    pub fn sample_ns(&self, index: u64) -> i64 {
        let offset = (index as f64 * 1e9 / self.fs).round();
        let offset = if offset < i64::MAX as f64 {
            offset as i64
        } else {
            i64::MAX
        };
        self.start_ns.saturating_add(offset)
    }

    /// The messages of round `sequence`, whose first sample has index `index`.
    pub fn encode(&self, sequence: u64, index: u64, block: &Block) -> Vec<Outgoing> {
        let t0 = self.sample_ns(index);
        let mut out = Vec::with_capacity(self.accel_keys.len() + 3);
        for ((key, sensor), values) in self.accel_keys.iter().zip(&block.accel) {
            let b = SampleBatch {
                sensor_id: sensor.clone(),
                sequence,
                first_sample_ns: t0,
                sample_rate_hz: self.fs,
                quantity: Quantity::AccelerationMS2 as i32,
                values: values.iter().map(|&v| v as f32).collect(),
            };
            out.push(Outgoing {
                key: key.clone(),
                schema: names::SAMPLE_BATCH,
                payload: b.encode_to_vec(),
            });
        }
        if let Some(angle) = &block.angle_rad {
            let b = AngleBatch {
                sensor_id: format!("{}-encoder", self.sensor_prefix),
                sequence,
                first_sample_ns: t0,
                sample_rate_hz: self.fs,
                angle_rad: angle.clone(),
            };
            out.push(Outgoing {
                key: self.encoder_key.clone(),
                schema: names::ANGLE_BATCH,
                payload: b.encode_to_vec(),
            });
        }
        if let Some(p) = &block.pulses {
            let b = PulseBatch {
                sensor_id: format!("{}-tacho", self.sensor_prefix),
                sequence,
                first_sample_ns: t0,
                sample_rate_hz: self.fs,
                sample_count: u32::try_from(block.len()).unwrap_or(u32::MAX),
                pulses_per_rev: p.pulses_per_rev,
                pulse_sample_index: p.index.clone(),
            };
            out.push(Outgoing {
                key: self.tacho_key.clone(),
                schema: names::PULSE_BATCH,
                payload: b.encode_to_vec(),
            });
        }
        if let (Some(key), Some(torque)) = (&self.torque_key, &block.torque_nm) {
            let b = SampleBatch {
                sensor_id: format!("{}-torque", self.sensor_prefix),
                sequence,
                first_sample_ns: t0,
                sample_rate_hz: self.fs,
                quantity: Quantity::TorqueNm as i32,
                values: torque.iter().map(|&v| v as f32).collect(),
            };
            out.push(Outgoing {
                key: key.clone(),
                schema: names::SAMPLE_BATCH,
                payload: b.encode_to_vec(),
            });
        }
        out
    }
}

/// Schedules stream time against one start instant of the tokio clock.
#[derive(Debug, Clone, Copy)]
pub struct Pacer {
    start: Instant,
    rate: Rate,
}

impl Pacer {
    /// Starts the clock now.
    pub fn start(rate: Rate) -> Self {
        Self {
            start: Instant::now(),
            rate,
        }
    }

    /// When stream time `stream_s` is due (`None` at [`Rate::Max`]).
    pub fn due(&self, stream_s: f64) -> Option<Instant> {
        match self.rate {
            Rate::Max => None,
            Rate::Factor(x) => {
                let wall = (stream_s / x).clamp(0.0, 1e9);
                Some(self.start + Duration::from_secs_f64(wall))
            }
        }
    }

    /// Waits until `stream_s` is due.
    pub async fn wait(&self, stream_s: f64) {
        if let Some(at) = self.due(stream_s) {
            tokio::time::sleep_until(at).await;
        }
    }
}

/// Where messages go (a Zenoh session, or a test's vector).
pub trait Sink {
    fn put(&mut self, msg: Outgoing) -> impl Future<Output = Result<(), SourceError>> + Send;
}

/// Puts on a Zenoh session with the protobuf encoding and congestion control `Block`.
pub struct ZenohSink<'s> {
    pub session: &'s Session,
}

impl Sink for ZenohSink<'_> {
    async fn put(&mut self, msg: Outgoing) -> Result<(), SourceError> {
        self.session
            .put(msg.key.as_str(), msg.payload)
            .encoding(protobuf_encoding(msg.schema))
            .congestion_control(CongestionControl::Block)
            .await
            .map_err(|e| {
                SourceError::Session(SessionError::Transport {
                    what: "put",
                    key: msg.key.clone(),
                    detail: e.to_string(),
                })
            })
    }
}

/// What a publishing run did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PublishStats {
    /// Rounds published (each stream got this many batches).
    pub rounds: u64,
    /// Messages put.
    pub messages: u64,
    /// Samples per stream.
    pub samples: u64,
    /// Stream time covered [s].
    pub stream_s: f64,
    /// Ended by the stop signal rather than by the source.
    pub stopped: bool,
}

fn check_config(cfg: &StreamConfig, source: &dyn SampleSource) -> Result<usize, SourceError> {
    let fs = source.sample_rate_hz();
    if !(fs.is_finite() && fs > 0.0) {
        return Err(SourceError::Recording(format!(
            "sample rate {fs} Hz: must be > 0"
        )));
    }
    if !(cfg.batch_s.is_finite() && cfg.batch_s > 0.0 && cfg.batch_s <= MAX_BATCH_S) {
        return Err(SourceError::Config {
            what: "--batch-s",
            value: cfg.batch_s.to_string(),
            allowed: format!("allowed 0 < S ≤ {MAX_BATCH_S}"),
        });
    }
    if cfg.accel_channels.len() != source.accel_channels() {
        return Err(SourceError::Config {
            what: "accelerometer channels",
            value: cfg.accel_channels.join(","),
            allowed: format!("the source has {} channel(s)", source.accel_channels()),
        });
    }
    if let Some(c) = cfg.accel_channels.iter().find(|c| {
        c.is_empty()
            || !c
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || "_-".contains(ch))
    }) {
        return Err(SourceError::Config {
            what: "channel",
            value: format!("\"{c}\""),
            allowed: "allowed a name of [A-Za-z0-9_-]".into(),
        });
    }
    Ok(((cfg.batch_s * fs).round() as usize).max(1))
}

/// Publishes `source` into `sink` until it ends or `stop` resolves. The samples are made on
/// a blocking thread; the round in hand is finished before stopping.
pub async fn publish<S: Sink>(
    sink: &mut S,
    cfg: &StreamConfig,
    mut source: Box<dyn SampleSource>,
    stop: impl Future<Output = ()>,
) -> Result<PublishStats, SourceError> {
    let n = check_config(cfg, source.as_ref())?;
    let fs = source.sample_rate_hz();
    let batcher = Batcher::new(cfg, fs);
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Block>(PREFETCH);
    let producer = tokio::task::spawn_blocking(move || {
        while let Some(block) = source.next_block(n) {
            if block.is_empty() || tx.blocking_send(block).is_err() {
                break;
            }
        }
    });
    let pacer = Pacer::start(cfg.rate);
    let mut stats = PublishStats::default();
    tokio::pin!(stop);
    let result = loop {
        let block = tokio::select! {
            b = rx.recv() => match b { Some(b) => b, None => break Ok(()) },
            () = &mut stop => { stats.stopped = true; break Ok(()) }
        };
        let end = stats.samples + block.len() as u64;
        tokio::select! {
            () = pacer.wait(end as f64 / fs) => {}
            () = &mut stop => { stats.stopped = true; break Ok(()) }
        }
        let mut failed = None;
        for msg in batcher.encode(stats.rounds, stats.samples, &block) {
            if let Err(e) = sink.put(msg).await {
                failed = Some(e);
                break;
            }
            stats.messages += 1;
        }
        if let Some(e) = failed {
            break Err(e);
        }
        stats.rounds += 1;
        stats.samples = end;
        stats.stream_s = end as f64 / fs;
    };
    drop(rx);
    // The producer sees the closed channel at its next send and ends.
    let _ = producer.await;
    result.map(|()| stats)
}

/// Waits (at most `wait`) until the session is connected to a peer or router; else
/// [`SourceError::Unreachable`]. A peer session with a `connect` endpoint opens at once and
/// retries in the background, so without this an absent daemon would go unnoticed.
pub async fn wait_connected(
    session: &Session,
    endpoint: &str,
    wait: Duration,
) -> Result<(), SourceError> {
    let deadline = Instant::now() + wait;
    loop {
        let info = session.info();
        if info.peers_zid().await.next().is_some() || info.routers_zid().await.next().is_some() {
            return Ok(());
        }
        if Instant::now() >= deadline {
            return Err(SourceError::Unreachable {
                endpoint: endpoint.to_string(),
                seconds: wait.as_secs_f64(),
            });
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Waits (at most `wait`) until some subscriber matches `key`, so the first batches are
/// not put before the subscriptions have reached us. Returns whether one matched.
pub async fn wait_subscribed(session: &Session, key: &str, wait: Duration) -> bool {
    let Ok(publisher) = session.declare_publisher(key.to_string()).await else {
        return false;
    };
    let deadline = Instant::now() + wait;
    loop {
        if publisher
            .matching_status()
            .await
            .is_ok_and(|s| s.matching())
        {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::recording::AccelChannel;

    struct VecSink {
        start: Instant,
        got: Vec<(Duration, Outgoing)>,
    }

    impl Sink for VecSink {
        async fn put(&mut self, msg: Outgoing) -> Result<(), SourceError> {
            self.got.push((self.start.elapsed(), msg));
            Ok(())
        }
    }

    fn recording(n: usize) -> Recording {
        Recording {
            sample_rate_hz: 1000.0,
            start_s: 0.0,
            accel: vec![AccelChannel {
                name: String::new(),
                values: (0..n).map(|i| i as f64 * 0.25).collect(),
            }],
            angle_rad: Some((0..n).map(|i| i as f64 * 1e-3).collect()),
            torque_nm: Some(vec![20.0; n]),
            tacho_v: None,
        }
    }

    fn config(rate: Rate) -> StreamConfig {
        StreamConfig {
            topics: Topics::new("cyclomon"),
            machine: "drive1".into(),
            accel_channels: vec!["a1".into()],
            sensor_prefix: "test".into(),
            batch_s: 0.1,
            rate,
            start_ns: 1_000_000_000_000,
            torque: true,
        }
    }

    #[test]
    fn rates_parse() {
        assert_eq!("max".parse::<Rate>(), Ok(Rate::Max));
        assert_eq!("0".parse::<Rate>(), Ok(Rate::Max));
        assert_eq!("2.5".parse::<Rate>(), Ok(Rate::Factor(2.5)));
        for bad in ["-1", "nan", "inf", "fast", ""] {
            assert!(bad.parse::<Rate>().is_err(), "{bad}");
        }
    }

    #[test]
    fn batches_carry_times_sequences_and_values() {
        let cfg = config(Rate::Max);
        let b = Batcher::new(&cfg, 1000.0);
        let block = RecordingSource::new(recording(300), false)
            .expect("ok")
            .next_block(100)
            .expect("a block");
        let out = b.encode(3, 300, &block);
        assert_eq!(out.len(), 3);
        assert_eq!(out[0].key, "cyclomon/drive1/accel/a1");
        assert_eq!(out[1].key, "cyclomon/drive1/encoder");
        assert_eq!(out[2].key, "cyclomon/drive1/torque");
        let a = SampleBatch::decode(out[0].payload.as_slice()).expect("decodes");
        assert_eq!(a.sequence, 3);
        assert_eq!(a.first_sample_ns, 1_000_000_000_000 + 300_000_000);
        assert_eq!(a.values.len(), 100);
        assert_eq!(a.values[5], 1.25);
        assert_eq!(a.sensor_id, "test-accel-a1");
        let t = SampleBatch::decode(out[2].payload.as_slice()).expect("decodes");
        assert_eq!(t.quantity, Quantity::TorqueNm as i32);
    }

    #[test]
    fn empty_or_ragged_recordings_are_refused() {
        assert!(matches!(
            RecordingSource::new(recording(0), false),
            Err(SourceError::Recording(_))
        ));
        let mut r = recording(10);
        r.angle_rad = Some(vec![0.0; 9]);
        let e = RecordingSource::new(r, false).expect_err("refused");
        assert_eq!(e.exit_code(), ExitCode::DataErr);
    }

    #[test]
    fn a_looping_recording_starts_over() {
        let mut s = RecordingSource::new(recording(250), true).expect("ok");
        let lens: Vec<usize> = (0..4)
            .map(|_| s.next_block(100).expect("b").len())
            .collect();
        assert_eq!(lens, vec![100, 100, 50, 100]);
        let mut s = RecordingSource::new(recording(250), false).expect("ok");
        assert_eq!((0..4).filter_map(|_| s.next_block(100)).count(), 3);
    }

    /// Paused tokio time: round k is due at start + k·0.1 s / rate, measured from the start
    /// instant, so 50 waits accumulate no drift.
    #[tokio::test(start_paused = true)]
    async fn pacing_follows_the_start_instant_without_drift() {
        let rate = 2.0;
        let t0 = Instant::now();
        let pacer = Pacer::start(Rate::Factor(rate));
        for k in 1..=50u32 {
            let stream_s = f64::from(k) * 0.1;
            pacer.wait(stream_s).await;
            let due = stream_s / rate;
            let at = t0.elapsed().as_secs_f64();
            assert!((at - due).abs() < 2e-3, "round {k} at {at}, due {due}");
        }
        assert_eq!(Pacer::start(Rate::Max).due(1.0), None);
    }

    #[tokio::test(start_paused = true)]
    async fn max_rate_does_not_wait_and_stop_ends_the_run() {
        let mut sink = VecSink {
            start: Instant::now(),
            got: Vec::new(),
        };
        let src = RecordingSource::new(recording(1000), false).expect("ok");
        let stats = publish(
            &mut sink,
            &config(Rate::Max),
            Box::new(src),
            std::future::pending(),
        )
        .await
        .expect("publishes");
        assert_eq!(stats.rounds, 10);
        assert!(sink.got.iter().all(|(at, _)| at.is_zero()));
        let src = RecordingSource::new(recording(1000), true).expect("ok");
        let stats = publish(&mut sink, &config(Rate::Max), Box::new(src), async {})
            .await
            .expect("stops");
        assert!(stats.stopped);
    }

    /// A tacho of 0 V with trapezoid pulses of 5 V whose ramps take 10 samples, starting
    /// 0.3 sample after `starts[k]`: level 2.5 V (middle of the range) is crossed at
    /// `start + 5.3`, so the edge is sample `start + 5`, and confirmed (3.0 V, level +
    /// 10 % of the range) only at `start + 7`.
    fn trapezoid_tacho(n: usize, starts: &[usize]) -> Vec<f64> {
        (0..n)
            .map(|i| {
                starts
                    .iter()
                    .map(|&a| {
                        let t = i as f64 - a as f64 - 0.3;
                        (0.5 * t).clamp(0.0, 5.0) - (0.5 * (t - 30.0)).clamp(0.0, 5.0)
                    })
                    .fold(0.0, f64::max)
            })
            .collect()
    }

    fn tacho_recording(n: usize, starts: &[usize]) -> Recording {
        let mut r = recording(n);
        r.angle_rad = None;
        r.tacho_v = Some(trapezoid_tacho(n, starts));
        r
    }

    #[test]
    fn tacho_edges_go_to_the_batch_of_their_crossing_exactly() {
        // Crossings at 99.3 (confirmed at 101, in the next batch), 250.3, 405.3, 699.3.
        let starts = [94, 245, 400, 694];
        let src = RecordingSource::new(tacho_recording(1000, &starts), false)
            .expect("ok")
            .with_tacho(3)
            .expect("tacho");
        assert_eq!(src.pulse_count(), Some(4));
        let mut src = src;
        let mut got = Vec::new();
        let mut first = 0usize;
        while let Some(b) = src.next_block(100) {
            assert!(b.angle_rad.is_none(), "the tacho replaces the encoder");
            let p = b.pulses.as_ref().expect("pulses in every block");
            assert_eq!(p.pulses_per_rev, 3);
            assert!(p.index.windows(2).all(|w| w[0] < w[1]));
            assert!(p.index.iter().all(|&i| (i as usize) < b.accel[0].len()));
            got.extend(p.index.iter().map(|&i| first + i as usize));
            first += b.len();
        }
        assert_eq!(first, 1000);
        assert_eq!(got, vec![99, 250, 405, 699]);
    }

    #[test]
    fn tacho_batches_carry_count_indices_and_replace_the_encoder() {
        let cfg = config(Rate::Max);
        let b = Batcher::new(&cfg, 1000.0);
        let mut src = RecordingSource::new(tacho_recording(300, &[10, 150]), false)
            .expect("ok")
            .with_tacho(2)
            .expect("tacho");
        let _ = src.next_block(100);
        let block = src.next_block(100).expect("second block");
        let out = b.encode(1, 100, &block);
        let keys: Vec<&str> = out.iter().map(|m| m.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "cyclomon/drive1/accel/a1",
                "cyclomon/drive1/tacho",
                "cyclomon/drive1/torque"
            ]
        );
        assert_eq!(out[1].schema, names::PULSE_BATCH);
        let p = PulseBatch::decode(out[1].payload.as_slice()).expect("decodes");
        assert_eq!(p.sensor_id, "test-tacho");
        assert_eq!(p.sequence, 1);
        assert_eq!(p.first_sample_ns, 1_000_000_000_000 + 100_000_000);
        assert_eq!(p.sample_rate_hz, 1000.0);
        assert_eq!(p.sample_count, 100);
        assert_eq!(p.pulses_per_rev, 2);
        assert_eq!(p.pulse_sample_index, vec![55]);
    }

    #[test]
    fn a_tacho_needs_the_column_and_a_sane_count() {
        let e = RecordingSource::new(recording(10), false)
            .expect("ok")
            .with_tacho(1)
            .expect_err("no tacho_v");
        assert_eq!(e.exit_code(), ExitCode::Usage);
        assert!(e.to_string().contains("tacho_v"), "{e}");
        for bad in [0, MAX_TACHO_PPR + 1] {
            let e = RecordingSource::new(tacho_recording(10, &[]), false)
                .expect("ok")
                .with_tacho(bad)
                .expect_err("refused");
            assert_eq!(e.exit_code(), ExitCode::Usage);
        }
        // A flat tacho has no edge: empty pulse lists, still one batch per round.
        let mut src = RecordingSource::new(tacho_recording(10, &[]), false)
            .expect("ok")
            .with_tacho(1)
            .expect("ok");
        assert_eq!(src.pulse_count(), Some(0));
        assert_eq!(
            src.next_block(5).and_then(|b| b.pulses).map(|p| p.index),
            Some(vec![])
        );
    }

    #[test]
    fn a_looping_tacho_repeats_its_edges_every_pass() {
        let mut src = RecordingSource::new(tacho_recording(200, &[20]), true)
            .expect("ok")
            .with_tacho(1)
            .expect("tacho");
        let idx: Vec<Vec<u32>> = (0..4)
            .map(|_| src.next_block(100).and_then(|b| b.pulses).expect("b").index)
            .collect();
        assert_eq!(idx, vec![vec![25], vec![], vec![25], vec![]]);
    }

    #[test]
    fn a_bad_batch_length_is_a_usage_error() {
        let mut cfg = config(Rate::Max);
        cfg.batch_s = 0.0;
        let src = RecordingSource::new(recording(10), false).expect("ok");
        let e = check_config(&cfg, &src).expect_err("refused");
        assert_eq!(e.exit_code(), ExitCode::Usage);
        cfg.batch_s = 0.1;
        cfg.accel_channels = vec!["a/1".into()];
        assert!(check_config(&cfg, &src).is_err());
    }
}
