//! Ingest: Zenoh sensor samples → checked, typed events in one bounded queue per machine.
//!
//! The Zenoh callbacks only decode (at the edge), check and `try_send`; no DSP ever runs in
//! a callback, and a callback never blocks (a full queue drops the batch and counts it,
//! `cyclomon_queue_dropped_total{queue="ingest"}`). The per-machine pipeline consumes the
//! [`SensorEvent`]s on a worker thread (`std::sync::mpsc::Receiver::recv`).
//!
//! A batch is **rejected** — counted in `cyclomon_batches_rejected_total{machine,stream,reason}`,
//! logged once per burst (at most once per `ingest.reject_log_interval_s` per machine, stream
//! and reason, with the number suppressed), and otherwise without effect — when it
//! ([`RejectReason`]): does not decode; carries another encoding; holds NaN/Inf values; has a
//! sample rate that is not finite, below 1 Hz or above 10 MHz, or off the stream's first-seen
//! rate by more than 1 % (`bad_rate`); is empty or longer than
//! `ingest.max_batch_samples`; goes back in sequence (see below); names an unknown machine or
//! channel, or a stream the machine is not configured for; says it holds another quantity
//! than the key; or (tacho) has pulse indices that are not increasing within the batch or a
//! pulses-per-rev other than configured; or ends more than `ingest.max_future_s` ahead of
//! the daemon's clock (`time_future`, checked before the stream's state sees it).
//!
//! **Sequence numbers**, per stream (machine × stream × channel): the first batch sets the
//! origin; `n + 1` is the normal case; a jump forward is a gap (`cyclomon_sequence_gaps_total`)
//! and an [`SensorEvent::Gap`] goes into the queue before the batch so the pipeline resets its
//! block; a number that does not increase is rejected (`sequence_back`) — unless the batch
//! starts after the end of the last accepted one, which is a sensor restart: a gap, accepted.
//! A batch whose first-sample time is off the previous batch's end by more than half a batch
//! (and at least two sample periods) while its number follows is a time jump
//! (`cyclomon_time_jumps_total`), also signalled as a `Gap`. A batch dropped because the
//! queue was full leaves a hole too: the next batch of that stream is preceded by a `Gap`.
//!
//! **Resync.** One forged or stray batch must not lock the real sensor out (issue 12): a
//! batch with a number far ahead, or a first batch at another rate, would otherwise make
//! every real batch `sequence_back` or `bad_rate`. Each batch the stream's state refuses
//! for those reasons is also checked against the run of refused batches before it: if it
//! follows the previous one (number + 1, time within the time-jump tolerance of its end,
//! same rate within 1 %), the run grows, else it starts again at this batch. The
//! [`RESYNC_BATCHES`]th batch of a run (the 4 before it stay rejected) is accepted as a
//! sensor restart: a `Gap` goes into the queue, it is counted in
//! `cyclomon_sequence_gaps_total`, and the stream's number, time and rate are taken from the
//! run. Any batch the state accepts ends the run (so duplicates of a live stream never
//! resync it).
//!
//! Times are ns since the Unix epoch; sample rates in Hz; accelerations in m/s² (model units
//! for simulated streams), torques in N·m, angles in rad.

use std::collections::HashMap;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::Session;
use zenoh::pubsub::Subscriber;

use super::clock::now_ns;
use super::codec::{CodecError, decode_protobuf};
use super::config::{AngleSource, Settings, TorqueSource};
use super::keys::Topics;
use super::metrics::Metrics;
use super::proto::{self, Quantity, names};
use super::session::SessionError;
use crate::pipeline::{GapCause, SensorEvent, StreamId};

/// Highest sample rate accepted [Hz].
pub const MAX_SAMPLE_RATE_HZ: f64 = 10.0e6;

/// Lowest sample rate accepted [Hz]: below it a batch's span overflows any sane time
/// arithmetic (issue 12: a batch at 1e-13 Hz crashed the pipeline).
pub const MIN_SAMPLE_RATE_HZ: f64 = 1.0;

/// Relative tolerance of a stream's sample rate against its first-seen rate.
pub const RATE_TOLERANCE: f64 = 0.01;

/// Consecutive consistent batches, each refused by the stream's state (`sequence_back`,
/// `bad_rate`), after which the stream is taken up again from them (a resync).
pub const RESYNC_BATCHES: u32 = 5;

/// Machine label used for batches naming no configured machine (keeps labels bounded).
pub const UNKNOWN_MACHINE: &str = "unknown";

/// The kind of a sensor stream (the `stream` label).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StreamKind {
    Accel,
    Encoder,
    Tacho,
    Torque,
}

impl StreamKind {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Accel => "accel",
            Self::Encoder => "encoder",
            Self::Tacho => "tacho",
            Self::Torque => "torque",
        }
    }
    fn from_key_chunk(s: &str) -> Option<Self> {
        Some(match s {
            "accel" => Self::Accel,
            "encoder" => Self::Encoder,
            "tacho" => Self::Tacho,
            "torque" => Self::Torque,
            _ => return None,
        })
    }
}

impl StreamKind {
    /// The kind of a stream.
    pub fn of(stream: StreamId) -> Self {
        match stream {
            StreamId::Accel(_) => Self::Accel,
            StreamId::Encoder => Self::Encoder,
            StreamId::Tacho => Self::Tacho,
            StreamId::Torque => Self::Torque,
        }
    }
}

/// A batch that passed every check, as the pipeline will see it.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedBatch {
    pub event: SensorEvent,
    /// Time of the first sample and the batch's duration [ns].
    pub first_ns: i64,
    pub duration_ns: i64,
}

impl CheckedBatch {
    fn new(event: SensorEvent, rate: f64) -> Self {
        let (first_ns, duration_ns) = span(
            event.header().map_or(0, |h| h.first_sample_ns),
            event.len(),
            rate,
        );
        Self {
            event,
            first_ns,
            duration_ns,
        }
    }
}

/// Why a batch was refused (the bounded `reason` label set).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RejectReason {
    Decode,
    Encoding,
    NonFinite,
    BadRate,
    Empty,
    Oversized,
    SequenceBack,
    UnknownMachine,
    UnknownChannel,
    UnexpectedStream,
    WrongQuantity,
    BadPulses,
    TimeFuture,
}

impl RejectReason {
    /// Every reason, for documentation and for creating the series up front.
    pub const ALL: [RejectReason; 13] = [
        Self::Decode,
        Self::Encoding,
        Self::NonFinite,
        Self::BadRate,
        Self::Empty,
        Self::Oversized,
        Self::SequenceBack,
        Self::UnknownMachine,
        Self::UnknownChannel,
        Self::UnexpectedStream,
        Self::WrongQuantity,
        Self::BadPulses,
        Self::TimeFuture,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Decode => "decode",
            Self::Encoding => "encoding",
            Self::NonFinite => "non_finite",
            Self::BadRate => "bad_rate",
            Self::Empty => "empty",
            Self::Oversized => "oversized",
            Self::SequenceBack => "sequence_back",
            Self::UnknownMachine => "unknown_machine",
            Self::UnknownChannel => "unknown_channel",
            Self::UnexpectedStream => "unexpected_stream",
            Self::WrongQuantity => "wrong_quantity",
            Self::BadPulses => "bad_pulses",
            Self::TimeFuture => "time_future",
        }
    }
}

/// A rejection with its detail (for the log line).
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub reason: RejectReason,
    pub detail: String,
}

fn reject(reason: RejectReason, detail: impl Into<String>) -> Rejection {
    Rejection {
        reason,
        detail: detail.into(),
    }
}

impl From<CodecError> for Rejection {
    fn from(e: CodecError) -> Self {
        match e {
            CodecError::Encoding { .. } => reject(RejectReason::Encoding, e.to_string()),
            CodecError::Decode { .. } => reject(RejectReason::Decode, e.to_string()),
        }
    }
}

/// What `handle` did with one sample (for tests and tracing).
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Queued (preceded by a `Gap` event when `gap` is set).
    Accepted { gap: Option<GapCause> },
    /// Refused; nothing else changed.
    Rejected(RejectReason),
    /// Valid but the queue was full: dropped and counted.
    Dropped,
}

#[derive(Debug, Default)]
struct SequenceState {
    last: Option<u64>,
    /// Sample rate of the stream's first accepted batch (or of its last resync) [Hz].
    rate: Option<f64>,
    /// The run of consecutive consistent batches the state refused (see Resync).
    run: Option<Run>,
    /// Expected first-sample time of the next batch [ns].
    next_start_ns: i64,
    /// Duration of the last batch [ns].
    last_duration_ns: i64,
    /// Batches of this stream dropped on a full queue since the last queued one.
    dropped: u64,
}

/// The last batch of a run of refused but mutually consistent batches.
#[derive(Debug, Clone, Copy)]
struct Run {
    last: u64,
    next_start_ns: i64,
    last_duration_ns: i64,
    rate: f64,
    count: u32,
}

/// How far a batch may start off the previous one's end before it is a time jump [ns].
fn time_tolerance(last_duration_ns: i64, duration_ns: i64, len: usize) -> i64 {
    let period_ns = if len > 0 { duration_ns / len as i64 } else { 0 };
    (last_duration_ns / 2).max(period_ns.saturating_mul(2))
}

impl SequenceState {
    /// What the state says of a batch: the gap it marks, or why it is refused.
    fn judge(
        &self,
        seq: u64,
        first_ns: i64,
        duration_ns: i64,
        len: usize,
        rate: f64,
    ) -> Result<Option<GapCause>, Rejection> {
        if let Some(r0) = self.rate
            && (rate - r0).abs() > RATE_TOLERANCE * r0
        {
            return Err(reject(
                RejectReason::BadRate,
                format!("sample_rate_hz {rate} but the stream runs at {r0} Hz (±1 %)"),
            ));
        }
        let Some(last) = self.last else {
            return Ok(None);
        };
        if seq <= last {
            if first_ns > self.next_start_ns {
                Ok(Some(GapCause::Restart))
            } else {
                Err(reject(
                    RejectReason::SequenceBack,
                    format!("sequence {seq} after {last}"),
                ))
            }
        } else if seq > last.saturating_add(1) {
            Ok(Some(GapCause::Sequence {
                lost: seq - last - 1,
            }))
        } else {
            let offset = first_ns.saturating_sub(self.next_start_ns);
            if offset.saturating_abs() > time_tolerance(self.last_duration_ns, duration_ns, len) {
                Ok(Some(GapCause::TimeJump { offset_ns: offset }))
            } else {
                Ok(None)
            }
        }
    }

    /// A refused batch: extends the run it follows or starts one; the run's length.
    fn follow(&mut self, seq: u64, first_ns: i64, duration_ns: i64, len: usize, rate: f64) -> u32 {
        let fits = self.run.is_some_and(|r| {
            r.last.checked_add(1) == Some(seq)
                && (rate - r.rate).abs() <= RATE_TOLERANCE * r.rate
                && first_ns.saturating_sub(r.next_start_ns).saturating_abs()
                    <= time_tolerance(r.last_duration_ns, duration_ns, len)
        });
        let count = if fits {
            self.run.map_or(1, |r| r.count + 1)
        } else {
            1
        };
        self.run = Some(Run {
            last: seq,
            next_start_ns: first_ns.saturating_add(duration_ns),
            last_duration_ns: duration_ns,
            rate,
            count,
        });
        count
    }
}

/// What ingest did with one stream kind of a machine.
#[derive(Debug, Default, Clone)]
struct StreamTally {
    accepted: u64,
    rejected: u64,
    dropped: u64,
    last_reason: &'static str,
    last_detail: String,
    last_reject_ns: i64,
    last_accept_ns: i64,
}

/// Ingest's tally of a machine's streams, shared with its status queryable (which must
/// not hold the [`Ingest`] itself: the queues close when the last `Ingest` goes).
#[derive(Debug, Default)]
pub struct StreamTallies(Mutex<std::collections::BTreeMap<&'static str, StreamTally>>);

impl StreamTallies {
    fn note(&self, kind: StreamKind, f: impl FnOnce(&mut StreamTally)) {
        if let Ok(mut map) = self.0.lock() {
            f(map.entry(kind.as_str()).or_default());
        }
    }

    fn accepted(&self, kind: StreamKind) {
        self.note(kind, |t| {
            t.accepted += 1;
            t.last_accept_ns = now_ns();
        });
    }

    fn rejected(&self, kind: StreamKind, r: &Rejection) {
        self.note(kind, |t| {
            t.rejected += 1;
            t.last_reason = r.reason.as_str();
            t.last_detail.clone_from(&r.detail);
            t.last_reject_ns = now_ns();
        });
    }

    fn dropped(&self, kind: StreamKind) {
        self.note(kind, |t| t.dropped += 1);
    }

    /// The tally as the status carries it, streams in name order.
    pub fn snapshot(&self) -> Vec<proto::StreamStatus> {
        let Ok(map) = self.0.lock() else {
            return Vec::new();
        };
        map.iter()
            .map(|(stream, t)| proto::StreamStatus {
                stream: (*stream).to_string(),
                batches_accepted: t.accepted,
                batches_rejected: t.rejected,
                batches_dropped: t.dropped,
                last_reject_reason: t.last_reason.to_string(),
                last_reject_detail: t.last_detail.clone(),
                last_reject_ns: t.last_reject_ns,
                last_accept_ns: t.last_accept_ns,
            })
            .collect()
    }
}

struct MachineIngest {
    id: String,
    tallies: Arc<StreamTallies>,
    channels: HashMap<String, usize>,
    angle_source: AngleSource,
    torque_stream: bool,
    tx: SyncSender<SensorEvent>,
    streams: Mutex<HashMap<StreamId, SequenceState>>,
}

/// (machine label, stream, reason): the rate-limited log's key.
type BurstKey = (String, &'static str, &'static str);

struct RejectLog {
    interval: Duration,
    /// Last logged and suppressed since, per key.
    last: Mutex<HashMap<BurstKey, (Instant, u64)>>,
}

impl RejectLog {
    fn note(&self, machine: &str, stream: &'static str, r: &Rejection, key: &str) {
        let Ok(mut map) = self.last.lock() else {
            return;
        };
        let now = Instant::now();
        let k = (machine.to_string(), stream, r.reason.as_str());
        match map.get_mut(&k) {
            Some((at, suppressed)) if now.duration_since(*at) < self.interval => {
                *suppressed += 1;
            }
            Some((at, suppressed)) => {
                tracing::warn!(machine, stream, reason = r.reason.as_str(), key, detail = %r.detail,
                    suppressed = *suppressed, "Batch rejected.");
                *at = now;
                *suppressed = 0;
            }
            None => {
                tracing::warn!(machine, stream, reason = r.reason.as_str(), key, detail = %r.detail,
                    "Batch rejected.");
                map.insert(k, (now, 0));
            }
        }
    }
}

/// Where a machine's angle comes from, for a rejection's detail.
fn angle_from(a: &AngleSource) -> &'static str {
    match a {
        AngleSource::Encoder => "an encoder",
        AngleSource::Tacho { .. } => "a tacho",
        AngleSource::Tacholess(_) => "its accelerometer (angle_source = \"tacholess\")",
    }
}

/// The receiving end of one machine's queue.
pub struct MachineQueue {
    pub machine: String,
    pub events: Receiver<SensorEvent>,
}

/// The edge of the daemon: checks sensor samples and feeds the per-machine queues.
/// Cheap to share (`Arc`); [`Ingest::handle`] is what the Zenoh callbacks call.
pub struct Ingest {
    topics: Topics,
    machines: HashMap<String, MachineIngest>,
    max_batch_samples: usize,
    /// How far a batch's end may lie ahead of the daemon's clock [ns].
    max_future_ns: i64,
    metrics: Arc<Metrics>,
    log: RejectLog,
}

impl Ingest {
    /// One bounded queue (`queues.ingest` events) per configured machine.
    pub fn new(settings: &Settings, metrics: Arc<Metrics>) -> (Arc<Self>, Vec<MachineQueue>) {
        let mut machines = HashMap::new();
        let mut queues = Vec::new();
        for m in &settings.machines {
            let (tx, rx) = sync_channel(settings.queues.ingest);
            let mut streams = vec!["accel"];
            // A tacholess machine's angle comes from its accelerometer: no angle stream.
            match m.angle_source {
                AngleSource::Encoder => streams.push("encoder"),
                AngleSource::Tacho { .. } => streams.push("tacho"),
                AngleSource::Tacholess(_) => {}
            }
            let torque_stream = matches!(m.torque, TorqueSource::Stream { .. });
            if torque_stream {
                streams.push("torque");
            }
            metrics.register_machine(&m.id, &streams);
            // Every reason of every stream at 0, so that a rate() alert has a series.
            for st in &streams {
                for r in RejectReason::ALL {
                    metrics
                        .batches_rejected
                        .with_label_values(&[m.id.as_str(), st, r.as_str()]);
                }
            }
            machines.insert(
                m.id.clone(),
                MachineIngest {
                    id: m.id.clone(),
                    tallies: Arc::default(),
                    channels: m
                        .accel_channels
                        .iter()
                        .enumerate()
                        .map(|(i, c)| (c.clone(), i))
                        .collect(),
                    angle_source: m.angle_source,
                    torque_stream,
                    tx,
                    streams: Mutex::new(HashMap::new()),
                },
            );
            queues.push(MachineQueue {
                machine: m.id.clone(),
                events: rx,
            });
        }
        // Batches for machines nobody configured, under the one bounded label.
        for st in ["accel", "encoder", "tacho", "torque"] {
            metrics.batches_rejected.with_label_values(&[
                UNKNOWN_MACHINE,
                st,
                RejectReason::UnknownMachine.as_str(),
            ]);
        }
        let ingest = Arc::new(Self {
            topics: Topics::new(settings.zenoh.prefix.clone()),
            machines,
            max_batch_samples: settings.ingest.max_batch_samples,
            max_future_ns: (settings.ingest.max_future_s * 1e9) as i64,
            metrics,
            log: RejectLog {
                interval: Duration::from_secs_f64(settings.ingest.reject_log_interval_s),
                last: Mutex::new(HashMap::new()),
            },
        });
        (ingest, queues)
    }

    /// Checks one sample (key, encoding as Zenoh displays it, payload) and queues it.
    /// Never blocks, never panics.
    pub fn handle(&self, key: &str, encoding: &str, payload: &[u8]) -> Outcome {
        let Some((machine_id, stream_chunk, channel)) = self.topics.parse_sensor_key(key) else {
            // Not one of our sensor keys (the wildcards only route matching keys here).
            return Outcome::Rejected(RejectReason::UnexpectedStream);
        };
        let Some(kind) = StreamKind::from_key_chunk(stream_chunk) else {
            return Outcome::Rejected(RejectReason::UnexpectedStream);
        };
        let Some(machine) = self.machines.get(machine_id) else {
            let r = reject(
                RejectReason::UnknownMachine,
                format!("machine \"{machine_id}\" is not configured"),
            );
            return self.rejected(UNKNOWN_MACHINE, kind, r, key);
        };
        match self
            .check(machine, kind, channel, encoding, payload)
            .and_then(|b| self.check_time(b, now_ns()))
        {
            Ok(batch) => self.enqueue(machine, batch, key),
            Err(r) => {
                machine.tallies.rejected(kind, &r);
                self.rejected(&machine.id, kind, r, key)
            }
        }
    }

    /// The tally of `machine`'s streams (for its status), if it is configured.
    pub fn tallies(&self, machine: &str) -> Option<Arc<StreamTallies>> {
        self.machines.get(machine).map(|m| Arc::clone(&m.tallies))
    }

    fn rejected(&self, machine: &str, kind: StreamKind, r: Rejection, key: &str) -> Outcome {
        self.metrics
            .batches_rejected
            .with_label_values(&[machine, kind.as_str(), r.reason.as_str()])
            .inc();
        self.log.note(machine, kind.as_str(), &r, key);
        Outcome::Rejected(r.reason)
    }

    /// Decodes and checks; the batch as the pipeline will see it.
    fn check(
        &self,
        m: &MachineIngest,
        kind: StreamKind,
        channel: Option<&str>,
        encoding: &str,
        payload: &[u8],
    ) -> Result<CheckedBatch, Rejection> {
        match kind {
            StreamKind::Accel => {
                let ch = channel.unwrap_or("");
                let Some(&idx) = m.channels.get(ch) else {
                    return Err(reject(
                        RejectReason::UnknownChannel,
                        format!("channel \"{ch}\" is not configured for machine {}", m.id),
                    ));
                };
                let b: proto::SampleBatch =
                    decode_protobuf(encoding, names::SAMPLE_BATCH, payload)?;
                self.check_samples(&b, Quantity::AccelerationMS2)?;
                let rate = b.sample_rate_hz;
                let event = SensorEvent::Accel {
                    channel: idx,
                    batch: b.into(),
                };
                Ok(CheckedBatch::new(event, rate))
            }
            StreamKind::Torque => {
                if !m.torque_stream {
                    return Err(reject(
                        RejectReason::UnexpectedStream,
                        format!("machine {} has torque_stream = false", m.id),
                    ));
                }
                let b: proto::SampleBatch =
                    decode_protobuf(encoding, names::SAMPLE_BATCH, payload)?;
                self.check_samples(&b, Quantity::TorqueNm)?;
                let rate = b.sample_rate_hz;
                Ok(CheckedBatch::new(SensorEvent::Torque(b.into()), rate))
            }
            StreamKind::Encoder => {
                if m.angle_source != AngleSource::Encoder {
                    return Err(reject(
                        RejectReason::UnexpectedStream,
                        format!(
                            "machine {} takes its angle from {}",
                            m.id,
                            angle_from(&m.angle_source)
                        ),
                    ));
                }
                let b: proto::AngleBatch = decode_protobuf(encoding, names::ANGLE_BATCH, payload)?;
                check_rate(b.sample_rate_hz)?;
                self.check_len(b.angle_rad.len())?;
                if let Some(i) = b.angle_rad.iter().position(|v| !v.is_finite()) {
                    return Err(reject(
                        RejectReason::NonFinite,
                        format!("angle_rad[{i}] = {}", b.angle_rad[i]),
                    ));
                }
                let rate = b.sample_rate_hz;
                Ok(CheckedBatch::new(SensorEvent::Angle(b.into()), rate))
            }
            StreamKind::Tacho => {
                let AngleSource::Tacho { pulses_per_rev } = m.angle_source else {
                    return Err(reject(
                        RejectReason::UnexpectedStream,
                        format!(
                            "machine {} takes its angle from {}",
                            m.id,
                            angle_from(&m.angle_source)
                        ),
                    ));
                };
                let b: proto::PulseBatch = decode_protobuf(encoding, names::PULSE_BATCH, payload)?;
                check_rate(b.sample_rate_hz)?;
                self.check_len(b.sample_count as usize)?;
                if b.pulses_per_rev != pulses_per_rev {
                    return Err(reject(
                        RejectReason::BadPulses,
                        format!(
                            "pulses_per_rev {} but machines.{}.tacho_ppr = {pulses_per_rev}",
                            b.pulses_per_rev, m.id
                        ),
                    ));
                }
                let mut prev: Option<u32> = None;
                for &i in &b.pulse_sample_index {
                    if i >= b.sample_count || prev.is_some_and(|p| i <= p) {
                        return Err(reject(
                            RejectReason::BadPulses,
                            format!(
                                "pulse_sample_index {i}: must increase and stay below sample_count {}",
                                b.sample_count
                            ),
                        ));
                    }
                    prev = Some(i);
                }
                let rate = b.sample_rate_hz;
                Ok(CheckedBatch::new(SensorEvent::Pulses(b.into()), rate))
            }
        }
    }

    /// A batch that ends further ahead of `now` than `ingest.max_future_s` is refused
    /// before it can touch the stream's state (issue 12: one batch stamped 2 h ahead made
    /// every real batch after it `sequence_back`).
    fn check_time(&self, b: CheckedBatch, now: i64) -> Result<CheckedBatch, Rejection> {
        let end = b.first_ns.saturating_add(b.duration_ns);
        let ahead = end.saturating_sub(now);
        if ahead > self.max_future_ns {
            return Err(reject(
                RejectReason::TimeFuture,
                format!(
                    "the batch ends {:.3} s ahead of the daemon's clock (allowed {:.3} s, \
                     ingest.max_future_s): check the sensor's clock",
                    ahead as f64 / 1e9,
                    self.max_future_ns as f64 / 1e9
                ),
            ));
        }
        Ok(b)
    }

    fn check_len(&self, n: usize) -> Result<(), Rejection> {
        if n == 0 {
            return Err(reject(RejectReason::Empty, "batch holds no sample"));
        }
        if n > self.max_batch_samples {
            return Err(reject(
                RejectReason::Oversized,
                format!(
                    "{n} samples > ingest.max_batch_samples = {}",
                    self.max_batch_samples
                ),
            ));
        }
        Ok(())
    }

    fn check_samples(&self, b: &proto::SampleBatch, expected: Quantity) -> Result<(), Rejection> {
        let q = Quantity::try_from(b.quantity).unwrap_or(Quantity::Unspecified);
        if q != Quantity::Unspecified && q != expected {
            return Err(reject(
                RejectReason::WrongQuantity,
                format!(
                    "quantity {} on a key for {}",
                    q.as_str_name(),
                    expected.as_str_name()
                ),
            ));
        }
        check_rate(b.sample_rate_hz)?;
        self.check_len(b.values.len())?;
        if let Some(i) = b.values.iter().position(|v| !v.is_finite()) {
            return Err(reject(
                RejectReason::NonFinite,
                format!("values[{i}] = {}", b.values[i]),
            ));
        }
        Ok(())
    }

    fn enqueue(&self, m: &MachineIngest, batch: CheckedBatch, key: &str) -> Outcome {
        let CheckedBatch {
            event,
            first_ns,
            duration_ns,
        } = batch;
        let stream = event.stream();
        let len = event.len();
        let kind = StreamKind::of(stream).as_str();
        let Some((seq, rate)) = event.header().map(|h| (h.sequence, h.sample_rate_hz)) else {
            return Outcome::Rejected(RejectReason::UnexpectedStream);
        };
        // The lock covers sequence state and the send so that events of one stream are
        // queued in the order their numbers were checked.
        let Ok(mut streams) = m.streams.lock() else {
            return Outcome::Dropped;
        };
        let st = streams.entry(stream).or_default();
        let mut cause = match st.judge(seq, first_ns, duration_ns, len, rate) {
            Ok(c) => {
                st.run = None;
                c
            }
            Err(r) => {
                if st.follow(seq, first_ns, duration_ns, len, rate) < RESYNC_BATCHES {
                    drop(streams);
                    m.tallies.rejected(StreamKind::of(stream), &r);
                    return self.rejected(&m.id, StreamKind::of(stream), r, key);
                }
                tracing::warn!(machine = %m.id, stream = kind, key, sequence = seq, rate,
                    "Stream resynchronised: {RESYNC_BATCHES} consistent batches were refused ({}); taken as a sensor restart.",
                    r.reason.as_str());
                st.run = None;
                st.rate = Some(rate);
                Some(GapCause::Restart)
            }
        };
        st.rate.get_or_insert(rate);
        if st.dropped > 0 && cause.is_none() {
            cause = Some(GapCause::QueueFull {
                dropped: st.dropped,
            });
        }
        if let Some(c) = cause {
            match c {
                GapCause::Sequence { .. } | GapCause::Restart => self
                    .metrics
                    .sequence_gaps
                    .with_label_values(&[&m.id, kind])
                    .inc(),
                GapCause::TimeJump { .. } => self
                    .metrics
                    .time_jumps
                    .with_label_values(&[&m.id, kind])
                    .inc(),
                GapCause::QueueFull { .. } => {}
            }
            if m.tx
                .try_send(SensorEvent::Gap { stream, cause: c })
                .is_err()
            {
                // No room even for the gap marker: drop the batch too; the marker is
                // retried with the next batch of this stream.
                st.dropped += 1;
                st.last = Some(seq);
                st.next_start_ns = first_ns.saturating_add(duration_ns);
                st.last_duration_ns = duration_ns;
                drop(streams);
                m.tallies.dropped(StreamKind::of(stream));
                self.count_drop(&m.id);
                return Outcome::Dropped;
            }
        }
        st.last = Some(seq);
        st.next_start_ns = first_ns.saturating_add(duration_ns);
        st.last_duration_ns = duration_ns;
        match m.tx.try_send(event) {
            Ok(()) => {
                st.dropped = 0;
                drop(streams);
                m.tallies.accepted(StreamKind::of(stream));
                self.metrics
                    .batches_received
                    .with_label_values(&[&m.id, kind])
                    .inc();
                self.metrics
                    .samples_received
                    .with_label_values(&[&m.id, kind])
                    .inc_by(len as u64);
                Outcome::Accepted { gap: cause }
            }
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                st.dropped += 1;
                drop(streams);
                m.tallies.dropped(StreamKind::of(stream));
                self.count_drop(&m.id);
                Outcome::Dropped
            }
        }
    }

    fn count_drop(&self, machine: &str) {
        self.metrics
            .queue_dropped
            .with_label_values(&[machine, "ingest"])
            .inc();
        tracing::debug!(
            machine,
            queue = "ingest",
            "Ingest queue full; batch dropped."
        );
    }

    /// Declares the wildcard sensor subscribers on `session`, each with a callback that only
    /// calls [`Ingest::handle`]. Keep the returned subscribers alive; dropping one undeclares it.
    pub async fn declare_subscribers(
        self: &Arc<Self>,
        session: &Session,
    ) -> Result<Vec<Subscriber<()>>, SessionError> {
        let mut subs = Vec::new();
        for key in self.topics.sensor_wildcards() {
            let ingest = Arc::clone(self);
            let sub = session
                .declare_subscriber(key.as_str())
                .callback(move |sample| {
                    let payload = sample.payload().to_bytes();
                    let encoding = sample.encoding().to_string();
                    ingest.handle(sample.key_expr().as_str(), &encoding, &payload);
                })
                .await
                .map_err(|e| SessionError::Transport {
                    what: "declare_subscriber",
                    key: key.clone(),
                    detail: e.to_string(),
                })?;
            subs.push(sub);
        }
        Ok(subs)
    }
}

fn check_rate(rate: f64) -> Result<(), Rejection> {
    if rate.is_finite() && (MIN_SAMPLE_RATE_HZ..=MAX_SAMPLE_RATE_HZ).contains(&rate) {
        Ok(())
    } else {
        Err(reject(
            RejectReason::BadRate,
            format!(
                "sample_rate_hz {rate}: allowed {MIN_SAMPLE_RATE_HZ} ≤ rate ≤ {MAX_SAMPLE_RATE_HZ}"
            ),
        ))
    }
}

/// (first-sample time, duration) [ns] of `n` samples at `rate` Hz.
fn span(first_ns: i64, n: usize, rate: f64) -> (i64, i64) {
    let d = (n as f64 * 1e9 / rate).round();
    let d = if d.is_finite() && d < i64::MAX as f64 {
        d as i64
    } else {
        i64::MAX
    };
    (first_ns, d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::proto::{PulseBatch, SampleBatch};
    use prost::Message;

    fn setup(capacity: usize) -> (Arc<Ingest>, Vec<MachineQueue>, Arc<Metrics>) {
        let mut s = Settings::defaults().expect("defaults");
        s.queues.ingest = capacity;
        let metrics = Arc::new(Metrics::new().expect("metrics"));
        let (i, q) = Ingest::new(&s, Arc::clone(&metrics));
        (i, q, metrics)
    }

    fn accel(seq: u64, n: usize, t0: i64) -> Vec<u8> {
        SampleBatch {
            sensor_id: "s".into(),
            sequence: seq,
            first_sample_ns: t0,
            sample_rate_hz: 1000.0,
            quantity: Quantity::AccelerationMS2 as i32,
            values: vec![0.5; n],
        }
        .encode_to_vec()
    }

    const ENC: &str = "application/protobuf;cyclomon.v1.SampleBatch";
    const KEY: &str = "cyclomon/drive1/accel/a1";

    #[test]
    fn consecutive_batches_pass_and_a_jump_is_a_gap() {
        let (ing, q, m) = setup(16);
        assert_eq!(
            ing.handle(KEY, ENC, &accel(5, 100, 0)),
            Outcome::Accepted { gap: None }
        );
        assert_eq!(
            ing.handle(KEY, ENC, &accel(6, 100, 100_000_000)),
            Outcome::Accepted { gap: None }
        );
        assert_eq!(
            ing.handle(KEY, ENC, &accel(9, 100, 400_000_000)),
            Outcome::Accepted {
                gap: Some(GapCause::Sequence { lost: 2 })
            }
        );
        let events: Vec<SensorEvent> = q[0].events.try_iter().collect();
        assert_eq!(events.len(), 4);
        assert!(matches!(
            events[2],
            SensorEvent::Gap {
                stream: StreamId::Accel(0),
                ..
            }
        ));
        assert_eq!(
            m.sequence_gaps
                .with_label_values(&["drive1", "accel"])
                .get(),
            1
        );
    }

    #[test]
    fn a_time_jump_with_consecutive_numbers_is_signalled() {
        let (ing, _q, m) = setup(16);
        ing.handle(KEY, ENC, &accel(1, 100, 0));
        let out = ing.handle(KEY, ENC, &accel(2, 100, 5_000_000_000));
        assert!(matches!(
            out,
            Outcome::Accepted {
                gap: Some(GapCause::TimeJump { .. })
            }
        ));
        assert_eq!(
            m.time_jumps.with_label_values(&["drive1", "accel"]).get(),
            1
        );
    }

    #[test]
    fn a_restarted_sensor_is_a_gap_not_a_lockout() {
        let (ing, _q, _m) = setup(16);
        ing.handle(KEY, ENC, &accel(100, 100, 0));
        assert_eq!(
            ing.handle(KEY, ENC, &accel(100, 100, 0)),
            Outcome::Rejected(RejectReason::SequenceBack)
        );
        assert_eq!(
            ing.handle(KEY, ENC, &accel(0, 100, 10_000_000_000)),
            Outcome::Accepted {
                gap: Some(GapCause::Restart)
            }
        );
    }

    #[test]
    fn a_full_queue_drops_counts_and_then_signals_the_hole() {
        let (ing, q, m) = setup(2);
        let mut t = 0;
        for seq in 0..4u64 {
            ing.handle(KEY, ENC, &accel(seq, 100, t));
            t += 100_000_000;
        }
        assert_eq!(
            m.queue_dropped
                .with_label_values(&["drive1", "ingest"])
                .get(),
            2
        );
        let drained: Vec<_> = q[0].events.try_iter().collect();
        assert_eq!(drained.len(), 2);
        let out = ing.handle(KEY, ENC, &accel(4, 100, t));
        assert_eq!(
            out,
            Outcome::Accepted {
                gap: Some(GapCause::QueueFull { dropped: 2 })
            }
        );
    }

    #[test]
    fn tacho_batches_are_checked_against_the_configured_pulses_per_rev() {
        let mut s = Settings::defaults().expect("defaults");
        s.machines[0].angle_source = AngleSource::Tacho { pulses_per_rev: 2 };
        let metrics = Arc::new(Metrics::new().expect("metrics"));
        let (ing, q) = Ingest::new(&s, Arc::clone(&metrics));
        let enc = "application/protobuf;cyclomon.v1.PulseBatch";
        let key = "cyclomon/drive1/tacho";
        let pulses = |seq: u64, ppr: u32, idx: Vec<u32>| PulseBatch {
            sensor_id: "t".into(),
            sequence: seq,
            first_sample_ns: seq as i64 * 1_000_000,
            sample_rate_hz: 1000.0,
            sample_count: 1,
            pulses_per_rev: ppr,
            pulse_sample_index: idx,
        };
        let mut b = pulses(0, 2, vec![]);
        b.sample_count = 1;
        assert_eq!(
            ing.handle(key, enc, &b.encode_to_vec()),
            Outcome::Accepted { gap: None }
        );
        let mut b = pulses(1, 2, vec![0, 3, 2]);
        b.sample_count = 10;
        assert_eq!(
            ing.handle(key, enc, &b.encode_to_vec()),
            Outcome::Rejected(RejectReason::BadPulses)
        );
        let mut b = pulses(1, 2, vec![0, 10]);
        b.sample_count = 10;
        assert_eq!(
            ing.handle(key, enc, &b.encode_to_vec()),
            Outcome::Rejected(RejectReason::BadPulses)
        );
        let b = pulses(1, 1, vec![0]);
        assert_eq!(
            ing.handle(key, enc, &b.encode_to_vec()),
            Outcome::Rejected(RejectReason::BadPulses)
        );
        let mut b = pulses(1, 2, vec![]);
        b.sample_count = 0;
        assert_eq!(
            ing.handle(key, enc, &b.encode_to_vec()),
            Outcome::Rejected(RejectReason::Empty)
        );
        // An encoder batch for a tacho machine is an unexpected stream.
        assert_eq!(
            ing.handle("cyclomon/drive1/encoder", "application/protobuf", &[]),
            Outcome::Rejected(RejectReason::UnexpectedStream)
        );
        assert_eq!(
            metrics
                .batches_rejected
                .with_label_values(&["drive1", "tacho", "bad_pulses"])
                .get(),
            3
        );
        let mut b = pulses(1, 2, vec![1, 4]);
        b.sample_count = 10;
        assert_eq!(
            ing.handle(key, enc, &b.encode_to_vec()),
            Outcome::Accepted { gap: None }
        );
        assert_eq!(q[0].events.try_iter().count(), 2);
    }

    fn accel_at(seq: u64, n: usize, t0: i64, rate: f64) -> Vec<u8> {
        SampleBatch {
            sensor_id: "s".into(),
            sequence: seq,
            first_sample_ns: t0,
            sample_rate_hz: rate,
            quantity: Quantity::AccelerationMS2 as i32,
            values: vec![0.5; n],
        }
        .encode_to_vec()
    }

    #[test]
    fn a_forged_batch_far_ahead_locks_the_stream_out_only_for_a_few_batches() {
        let (ing, q, m) = setup(64);
        // The real sensor: 100 samples at 1 kHz, 100 ms per batch.
        for k in 0..3u64 {
            ing.handle(KEY, ENC, &accel(k, 100, k as i64 * 100_000_000));
        }
        // Forged: number far ahead, time 2 h ahead (accepted as a gap, it poisons the state).
        let forged = accel(u64::MAX, 100, 7_200_000_000_000);
        assert!(matches!(
            ing.handle(KEY, ENC, &forged),
            Outcome::Accepted { .. }
        ));
        let gaps_before = m
            .sequence_gaps
            .with_label_values(&["drive1", "accel"])
            .get();
        let mut outcomes = Vec::new();
        for k in 3..10u64 {
            outcomes.push(ing.handle(KEY, ENC, &accel(k, 100, k as i64 * 100_000_000)));
        }
        let back = Outcome::Rejected(RejectReason::SequenceBack);
        assert_eq!(
            outcomes[..4],
            [back.clone(), back.clone(), back.clone(), back]
        );
        assert_eq!(
            outcomes[4],
            Outcome::Accepted {
                gap: Some(GapCause::Restart)
            }
        );
        assert_eq!(
            outcomes[5..],
            [
                Outcome::Accepted { gap: None },
                Outcome::Accepted { gap: None }
            ]
        );
        assert_eq!(
            m.sequence_gaps
                .with_label_values(&["drive1", "accel"])
                .get(),
            gaps_before + 1,
            "the resync is counted as a restart"
        );
        assert!(q[0].events.try_iter().count() >= 7);
    }

    #[test]
    fn a_batch_stamped_ahead_of_the_clock_is_refused_and_the_stream_goes_on() {
        let (ing, q, m) = setup(64);
        let t0 = now_ns() - 10_000_000_000;
        for k in 0..3u64 {
            let got = ing.handle(KEY, ENC, &accel(k, 100, t0 + k as i64 * 100_000_000));
            assert_eq!(got, Outcome::Accepted { gap: None });
        }
        // Two hours ahead, and the most extreme stamp there is: both refused.
        let two_hours = 7_200_000_000_000;
        for forged in [
            accel(1003, 100, now_ns() + two_hours),
            accel(u64::MAX, 100, i64::MAX),
        ] {
            assert_eq!(
                ing.handle(KEY, ENC, &forged),
                Outcome::Rejected(RejectReason::TimeFuture)
            );
        }
        // The real sensor goes on as if nothing had come.
        for k in 3..6u64 {
            let got = ing.handle(KEY, ENC, &accel(k, 100, t0 + k as i64 * 100_000_000));
            assert_eq!(got, Outcome::Accepted { gap: None }, "batch {k}");
        }
        assert_eq!(
            m.batches_rejected
                .with_label_values(&["drive1", "accel", "time_future"])
                .get(),
            2
        );
        assert_eq!(q[0].events.try_iter().count(), 6);
    }

    #[test]
    fn a_refused_batch_that_does_not_follow_the_run_starts_it_again() {
        let (ing, _q, _m) = setup(64);
        ing.handle(KEY, ENC, &accel(1000, 100, 10_000_000_000));
        // Old numbers whose times jump about: never a consistent run.
        for k in 0..12u64 {
            let t = if k % 2 == 0 { 0 } else { 5_000_000_000 };
            assert_eq!(
                ing.handle(KEY, ENC, &accel(k, 100, t + k as i64 * 100_000_000)),
                Outcome::Rejected(RejectReason::SequenceBack),
                "batch {k}"
            );
        }
    }

    #[test]
    fn rates_are_held_to_the_first_seen_rate_and_above_1_hz() {
        let (ing, _q, m) = setup(64);
        assert_eq!(
            ing.handle(KEY, ENC, &accel_at(0, 100, 0, 1e-13)),
            Outcome::Rejected(RejectReason::BadRate)
        );
        assert_eq!(
            ing.handle(KEY, ENC, &accel_at(0, 100, 0, 0.5)),
            Outcome::Rejected(RejectReason::BadRate)
        );
        assert_eq!(
            ing.handle(KEY, ENC, &accel_at(0, 100, 0, 1000.0)),
            Outcome::Accepted { gap: None }
        );
        // Within 1 %: the same stream.
        assert_eq!(
            ing.handle(KEY, ENC, &accel_at(1, 100, 100_000_000, 1005.0)),
            Outcome::Accepted { gap: None }
        );
        // 2 % off: refused, until a consistent run at the new rate resyncs the stream.
        let mut t = 200_000_000i64;
        let mut outs = Vec::new();
        for k in 2..7u64 {
            outs.push(ing.handle(KEY, ENC, &accel_at(k, 102, t, 1020.0)));
            t += 100_000_000;
        }
        assert!(
            outs[..4]
                .iter()
                .all(|o| *o == Outcome::Rejected(RejectReason::BadRate)),
            "{outs:?}"
        );
        assert_eq!(
            outs[4],
            Outcome::Accepted {
                gap: Some(GapCause::Restart)
            }
        );
        assert_eq!(
            ing.handle(KEY, ENC, &accel_at(7, 102, t, 1020.0)),
            Outcome::Accepted { gap: None }
        );
        assert_eq!(
            m.batches_rejected
                .with_label_values(&["drive1", "accel", "bad_rate"])
                .get(),
            6
        );
    }

    #[test]
    fn every_reject_reason_of_every_configured_stream_is_exported_at_zero() {
        let (_ing, _q, m) = setup(4);
        let text = m.render();
        for stream in ["accel", "encoder"] {
            for r in RejectReason::ALL {
                let series = format!(
                    "cyclomon_batches_rejected_total{{machine=\"drive1\",reason=\"{}\",stream=\"{stream}\"}} 0",
                    r.as_str()
                );
                assert!(text.contains(&series), "{series} missing:\n{text}");
            }
        }
        // The other labelled families a rate() alert would watch, at 0 as well.
        let expected = [
            "cyclomon_batches_rejected_total{machine=\"unknown\",reason=\"unknown_machine\",stream=\"accel\"} 0".to_string(),
            "cyclomon_time_jumps_total{machine=\"drive1\",stream=\"encoder\"} 0".to_string(),
            "cyclomon_sequence_gaps_total{machine=\"drive1\",stream=\"accel\"} 0".to_string(),
            "cyclomon_queue_dropped_total{machine=\"drive1\",queue=\"ingest\"} 0".to_string(),
        ]
        .into_iter()
        .chain(crate::service::metrics::ALARM_LEVELS.iter().map(|l| {
            format!("cyclomon_alarms_published_total{{level=\"{l}\",machine=\"drive1\"}} 0")
        }));
        for series in expected {
            assert!(text.contains(&series), "{series} missing:\n{text}");
        }
    }

    #[test]
    fn unknown_machine_is_counted_under_a_bounded_label() {
        let (ing, _q, m) = setup(4);
        let out = ing.handle("cyclomon/nosuch/accel/a1", ENC, &accel(0, 10, 0));
        assert_eq!(out, Outcome::Rejected(RejectReason::UnknownMachine));
        assert_eq!(
            m.batches_rejected
                .with_label_values(&[UNKNOWN_MACHINE, "accel", "unknown_machine"])
                .get(),
            1
        );
    }
}
