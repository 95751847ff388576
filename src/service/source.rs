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
//! **Stamps never run ahead of the clock** (with [`StreamConfig::behind_clock`], which the
//! commands set): the daemon refuses batches stamped more than `ingest.max_future_s`
//! ahead of its clock (`time_future`), and a stream paced faster than real time gains on
//! the clock by (1 − 1/rate) of its length. So sample 0 is stamped that much before
//! `start_ns` (the whole length at `--rate max`), and the last batch ends about when it
//! is put. An endless stream (`replay --loop`) at such a rate starts [`REBASE_S`] in the
//! past and is moved back by as much whenever a batch would end after the clock: the
//! daemon sees a time jump and starts a new block, nothing is refused.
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
//! The sources and the batching itself are the core's ([`crate::pipeline::feed`]); this
//! module encodes the batches as protobuf, keys them and paces them.

use std::future::Future;
use std::time::Duration;

use prost::Message;
use tokio::time::Instant;
use zenoh::Session;
use zenoh::qos::CongestionControl;

use super::codec::protobuf_encoding;
use super::keys::Topics;
use super::proto::{self, Quantity, names};
use super::session::SessionError;
use crate::error::{Classify, ExitCode};
pub use crate::pipeline::feed::{
    Block, DEFAULT_BATCH_S, FeedError, MAX_TACHO_PPR, Pulses, RecordingSource, SampleSource,
    SimSource,
};
use crate::pipeline::{SensorEvent, feed};

/// Blocks produced ahead of the publisher (the bound of the producer's channel).
pub const PREFETCH: usize = 4;

/// Longest batch accepted [s].
pub const MAX_BATCH_S: f64 = 10.0;

/// How far an endless stream paced faster than real time is stamped back at a time [s].
pub const REBASE_S: f64 = 600.0;

/// Why a source could not be set up or stopped publishing.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// A setting out of range (exit 64) or a recording that cannot be published (exit 65).
    #[error(transparent)]
    Feed(#[from] FeedError),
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
            Self::Feed(e) => e.exit_code(),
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
    /// Time of sample 0 [ns since the Unix epoch] (at real-time pacing; see
    /// `behind_clock`).
    pub start_ns: i64,
    /// Keep every stamp at or behind the wall clock (see the module docs): what a live
    /// daemon needs. Off, the stamps are `start_ns` + sample time whatever the pacing.
    pub behind_clock: bool,
    /// Put the torque too (the machine must have `torque_stream = true`).
    pub torque: bool,
}

/// One encoded message, ready to put.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    pub key: String,
    pub schema: &'static str,
    pub payload: Vec<u8>,
}

/// Cuts blocks into messages: the core's batches ([`feed::Batcher`]) encoded as protobuf
/// on their keys.
#[derive(Debug, Clone)]
pub struct Batcher {
    batches: feed::Batcher,
    accel_keys: Vec<String>,
    encoder_key: String,
    tacho_key: String,
    torque_key: String,
}

impl Batcher {
    pub fn new(cfg: &StreamConfig, fs: f64) -> Self {
        Self::starting_at(cfg, fs, cfg.start_ns)
    }

    /// As [`Batcher::new`], sample 0 stamped at `start_ns`.
    pub fn starting_at(cfg: &StreamConfig, fs: f64, start_ns: i64) -> Self {
        Self {
            batches: feed::Batcher::new(
                &cfg.accel_channels,
                &cfg.sensor_prefix,
                cfg.torque,
                fs,
                start_ns,
            ),
            accel_keys: cfg
                .accel_channels
                .iter()
                .map(|c| cfg.topics.accel(&cfg.machine, c))
                .collect(),
            encoder_key: cfg.topics.encoder(&cfg.machine),
            tacho_key: cfg.topics.tacho(&cfg.machine),
            torque_key: cfg.topics.torque(&cfg.machine),
        }
    }

    /// Time of sample `index` [ns since the epoch].
    pub fn sample_ns(&self, index: u64) -> i64 {
        self.batches.sample_ns(index)
    }

    /// Moves every later stamp back by `ns`.
    pub fn shift_back(&mut self, ns: i64) {
        self.batches.shift_back(ns);
    }

    /// The messages of round `sequence`, whose first sample has index `index`.
    pub fn encode(&self, sequence: u64, index: u64, block: &Block) -> Vec<Outgoing> {
        self.batches
            .batches(sequence, index, block)
            .into_iter()
            .filter_map(|ev| {
                let (key, schema, payload) = match ev {
                    SensorEvent::Accel { channel, batch } => (
                        self.accel_keys.get(channel)?.clone(),
                        names::SAMPLE_BATCH,
                        proto::SampleBatch::from_domain(batch, Quantity::AccelerationMS2)
                            .encode_to_vec(),
                    ),
                    SensorEvent::Angle(b) => (
                        self.encoder_key.clone(),
                        names::ANGLE_BATCH,
                        proto::AngleBatch::from(b).encode_to_vec(),
                    ),
                    SensorEvent::Pulses(b) => (
                        self.tacho_key.clone(),
                        names::PULSE_BATCH,
                        proto::PulseBatch::from(b).encode_to_vec(),
                    ),
                    SensorEvent::Torque(b) => (
                        self.torque_key.clone(),
                        names::SAMPLE_BATCH,
                        proto::SampleBatch::from_domain(b, Quantity::TorqueNm).encode_to_vec(),
                    ),
                    SensorEvent::Gap { .. } => return None,
                };
                Some(Outgoing {
                    key,
                    schema,
                    payload,
                })
            })
            .collect()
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
        return Err(FeedError::Recording(format!("sample rate {fs} Hz: must be > 0")).into());
    }
    if !(cfg.batch_s.is_finite() && cfg.batch_s > 0.0 && cfg.batch_s <= MAX_BATCH_S) {
        return Err(FeedError::Config {
            what: "--batch-s",
            value: cfg.batch_s.to_string(),
            allowed: format!("allowed 0 < S ≤ {MAX_BATCH_S}"),
        }
        .into());
    }
    if cfg.accel_channels.len() != source.accel_channels() {
        return Err(FeedError::Config {
            what: "accelerometer channels",
            value: cfg.accel_channels.join(","),
            allowed: format!("the source has {} channel(s)", source.accel_channels()),
        }
        .into());
    }
    if let Some(c) = cfg.accel_channels.iter().find(|c| {
        c.is_empty()
            || !c
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || "_-".contains(ch))
    }) {
        return Err(FeedError::Config {
            what: "channel",
            value: format!("\"{c}\""),
            allowed: "allowed a name of [A-Za-z0-9_-]".into(),
        }
        .into());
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
    let lead = if cfg.behind_clock {
        clock_lead_s(cfg.rate, source.remaining().map(|k| k as f64 / fs))
    } else {
        0.0
    };
    let mut batcher = Batcher::starting_at(cfg, fs, cfg.start_ns - (lead * 1e9) as i64);
    let endless_ahead = cfg.behind_clock && lead > 0.0 && source.remaining().is_none();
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
        if endless_ahead && batcher.sample_ns(end) > crate::service::clock::now_ns() {
            batcher.shift_back((REBASE_S * 1e9) as i64);
            tracing::debug!(
                back_s = REBASE_S,
                "Stamps moved back: the stream would run ahead of the clock."
            );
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

/// How far before `start_ns` sample 0 is stamped so that a stream of `length_s` seconds
/// (`None`: without end) paced at `rate` never runs ahead of the clock [s].
pub fn clock_lead_s(rate: Rate, length_s: Option<f64>) -> f64 {
    let gain = match rate {
        Rate::Max => 1.0,
        Rate::Factor(x) if x > 1.0 => 1.0 - 1.0 / x,
        Rate::Factor(_) => return 0.0,
    };
    match length_s {
        Some(s) => s * gain,
        None => REBASE_S,
    }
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
    use crate::io::recording::{AccelChannel, Recording};
    use crate::service::proto::{PulseBatch, SampleBatch};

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
            behind_clock: false,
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
            Err(FeedError::Recording(_))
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

    use std::sync::Arc;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// Checks the accelerometer stamps against the wall clock as they are put.
    #[derive(Default)]
    struct ClockSink {
        first_ns: Option<i64>,
        /// Largest (batch end − wall clock at the put) [ns].
        max_ahead_ns: i64,
        last_start_ns: i64,
        jumps_back: u64,
        batches: u64,
        put: Arc<AtomicU64>,
    }

    impl Sink for ClockSink {
        async fn put(&mut self, msg: Outgoing) -> Result<(), SourceError> {
            if msg.key.contains("/accel/") {
                let b = SampleBatch::decode(msg.payload.as_slice()).expect("decodes");
                let end =
                    b.first_sample_ns + (b.values.len() as f64 * 1e9 / b.sample_rate_hz) as i64;
                let ahead = end - crate::service::clock::now_ns();
                self.max_ahead_ns = if self.batches == 0 {
                    ahead
                } else {
                    self.max_ahead_ns.max(ahead)
                };
                self.first_ns.get_or_insert(b.first_sample_ns);
                if self.batches > 0 && b.first_sample_ns < self.last_start_ns {
                    self.jumps_back += 1;
                }
                self.last_start_ns = b.first_sample_ns;
                self.batches += 1;
                self.put.fetch_add(1, Ordering::Relaxed);
            }
            Ok(())
        }
    }

    #[tokio::test]
    async fn stamps_never_run_ahead_of_the_clock() {
        // 10 s of data at --rate max: sample 0 is stamped 10 s back, the last batch ends now.
        let mut cfg = config(Rate::Max);
        cfg.behind_clock = true;
        cfg.start_ns = crate::service::clock::now_ns();
        let mut sink = ClockSink::default();
        let src = RecordingSource::new(recording(10_000), false).expect("ok");
        publish(&mut sink, &cfg, Box::new(src), std::future::pending())
            .await
            .expect("publishes");
        assert_eq!(sink.batches, 100);
        assert!(sink.max_ahead_ns <= 0, "ahead by {} ns", sink.max_ahead_ns);
        let back_s = (cfg.start_ns - sink.first_ns.expect("batches")) as f64 / 1e9;
        assert!((back_s - 10.0).abs() < 1e-6, "sample 0 {back_s} s back");
        assert_eq!(sink.jumps_back, 0);

        // Without end, at --rate max: moved back whenever it would pass the clock.
        let mut sink = ClockSink::default();
        let src = RecordingSource::new(recording(1000), true).expect("ok");
        let put = Arc::clone(&sink.put);
        let stop = async move {
            // 20 000 rounds of 0.1 s: 2000 s of stream, over three times REBASE_S.
            while put.load(Ordering::Relaxed) < 20_000 {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        };
        let stats = publish(&mut sink, &cfg, Box::new(src), stop)
            .await
            .expect("publishes");
        assert!(stats.stopped);
        assert!(sink.max_ahead_ns <= 0, "ahead by {} ns", sink.max_ahead_ns);
        assert!(stats.stream_s >= 2000.0, "{} s", stats.stream_s);
        assert!(
            sink.jumps_back >= 3,
            "{} s of stream, {} jumps back",
            stats.stream_s,
            sink.jumps_back
        );

        // Real time or slower: stamped from start_ns, as given.
        assert_eq!(clock_lead_s(Rate::Factor(1.0), Some(10.0)), 0.0);
        assert_eq!(clock_lead_s(Rate::Factor(0.5), None), 0.0);
        assert!((clock_lead_s(Rate::Factor(4.0), Some(8.0)) - 6.0).abs() < 1e-12);
        assert_eq!(clock_lead_s(Rate::Factor(4.0), None), REBASE_S);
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
