//! A machine's worker thread: takes the machine's sensor events from its ingest queue and
//! its control messages (calibration outcomes, acknowledgements, reloads), runs them
//! through the machine's [`MachinePipeline`] and hands on what comes out: alarms to the
//! alarm queue and the history, spectra and indicator sets to their queues, calibration
//! jobs to the calibration thread, values to the metrics, the status to the queryables.
//! The conversions to protobuf are [`crate::service::convert`]'s; the worker only calls
//! them and queues the result.
//!
//! **Failure containment.** Every call into the pipeline runs under `catch_unwind`: a
//! panic (a bug reached by some input) is logged with its cause, counted in
//! `cyclomon_worker_failures_total{machine}`, and the pipeline is built again from its
//! settings (its analysis starts clean; the alarm history, the alarm state — every
//! indicator's levels and latches — and the alarm sequence are carried over, as across a
//! restart) and made `not_ok` with reason `internal_error` until its data are judged again. After [`MAX_FAILURES`] failures
//! within [`FAILURE_WINDOW`] the machine is given up: it stays `not_ok`/`internal_error`,
//! its data are discarded, `/readyz` reports it, and the other machines go on.

use std::collections::VecDeque;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use prost::Message;

use super::calibration::CalJob;
use super::commission::{Commissioning, Switch};
use super::persist::Persist;
use super::publishers::{OutgoingAlarm, OutgoingPut, Outlets};
use super::{DaemonError, TICK};
use crate::monitor::NotOkReason;
use crate::monitor::calibration::CalibrationOutcome;
use crate::pipeline::{
    AlarmRecord, BlockRecord, MachinePipeline, Outbox, PipelineSettings, SensorEvent,
};
use crate::service::clock::now_ns;
use crate::service::codec::protobuf_encoding;
use crate::service::config::Settings;
use crate::service::convert::{indicator_set, order_spectra, status_message};
use crate::service::keys::Topics;
use crate::service::metrics::{Metrics, Readiness};
use crate::service::notify::{Heartbeat, WatchdogFeed};
use crate::service::proto::{AcknowledgementResult, Alarm, Level, Status, names};

/// The `reason` of the event that announces a learned calibration in force
/// (docs/reference.md §6).
pub const CALIBRATED: &str = "calibrated";

/// How long a stopping worker waits for the publisher to confirm its last alarms before
/// the last write of its state file.
const STATE_FINISH_WAIT: Duration = Duration::from_secs(2);

/// Capacity of each worker's control queue.
const CONTROL_QUEUE: usize = 256;

/// Pipeline failures within [`FAILURE_WINDOW`] after which a machine is given up.
pub(super) const MAX_FAILURES: usize = 3;

/// The window in which [`MAX_FAILURES`] failures give a machine up.
pub(super) const FAILURE_WINDOW: Duration = Duration::from_secs(60);

/// Messages to a machine's worker besides the data.
pub(super) enum Control {
    Calibrated(CalibrationOutcome),
    Ack {
        indicator: Option<String>,
        who: String,
        reply: Option<tokio::sync::oneshot::Sender<AcknowledgementResult>>,
    },
    Reload(Box<PipelineSettings>),
    /// A reload (SIGHUP) was refused, and why: the settings in force stay; the status says so.
    ReloadRefused(String),
}

/// What the queryables read: kept up to date by the machine's worker.
#[derive(Debug, Default)]
pub(super) struct Shared {
    pub status: Status,
    pub history: VecDeque<Alarm>,
}

/// Locks a machine's [`Shared`], poisoned or not.
pub(super) fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// What every worker gets the same of.
#[derive(Clone)]
pub(super) struct WorkerContext {
    metrics: Arc<Metrics>,
    /// Where a machine given up after repeated failures is reported.
    readiness: Arc<Readiness>,
    topics: Topics,
    /// `zenoh.instance`, for the status.
    instance: String,
    /// `alarms.history_len`: how many alarms the history queryable keeps.
    history_len: usize,
    outlets: Outlets,
    /// The calibration thread's job queue.
    calibration: SyncSender<CalJob>,
    /// Where the machines' state files are kept (`None`: not persisted).
    state_dir: Option<std::path::PathBuf>,
}

impl WorkerContext {
    pub fn new(
        settings: &Settings,
        metrics: &Arc<Metrics>,
        readiness: &Arc<Readiness>,
        topics: &Topics,
        outlets: Outlets,
        calibration: SyncSender<CalJob>,
        state_dir: Option<std::path::PathBuf>,
    ) -> Self {
        Self {
            metrics: Arc::clone(metrics),
            readiness: Arc::clone(readiness),
            topics: topics.clone(),
            instance: settings.zenoh.instance.clone(),
            history_len: settings.alarms.history_len,
            outlets,
            calibration,
            state_dir,
        }
    }
}

/// What a worker reads: its machine's ingest queue and its control queue.
struct Inlets {
    events: Receiver<SensorEvent>,
    control: Receiver<Control>,
}

/// The pipeline's work against the machine time it covers (`observe_block`).
#[derive(Default)]
struct Load {
    /// Time spent in the pipeline since the last block.
    busy: Duration,
    /// End of the previous block [ns, data time]: blocks overlap, so the work per block
    /// is measured against the machine time between block ends.
    last_block_end_ns: Option<i64>,
}

impl Load {
    /// At the end of block `b`: the time spent on it and the machine time it stands for,
    /// both in s; the count of busy time starts again.
    fn block_done(&mut self, b: &BlockRecord) -> (f64, f64) {
        let span_s = match self.last_block_end_ns {
            Some(prev) if b.block_end_ns > prev => (b.block_end_ns - prev) as f64 * 1e-9,
            _ => b.duration_s,
        };
        self.last_block_end_ns = Some(b.block_end_ns);
        let busy_s = self.busy.as_secs_f64();
        self.busy = Duration::ZERO;
        (busy_s, span_s)
    }
}

/// One machine as the daemon holds it: its worker's control queue, snapshot and thread.
pub(super) struct MachineHandle {
    pub id: String,
    pub control: SyncSender<Control>,
    pub shared: Arc<Mutex<Shared>>,
    pub thread: Option<JoinHandle<()>>,
}

impl MachineHandle {
    /// Starts the worker of the machine at `index` in the configuration, on its `pipeline`
    /// and its ingest queue `events`: its control queue, its snapshot, its heartbeat, its
    /// metrics, its state restored from its state file (alarms of the file not yet
    /// confirmed published are queued again), its first status (so the queryables answer
    /// at once), its thread.
    pub fn start(
        mut pipeline: MachinePipeline,
        index: usize,
        events: Receiver<SensorEvent>,
        ctx: &WorkerContext,
        feed: &WatchdogFeed,
    ) -> Result<Self, DaemonError> {
        let id = pipeline.id().to_string();
        let (ctl_tx, ctl_rx) = sync_channel(CONTROL_QUEUE);
        let metrics = &ctx.metrics;
        metrics.register_machine(&id, &["accel", "encoder", "tacho", "torque"]);
        if pipeline.tacholess_status().is_some() {
            metrics.register_tacholess(&id);
        }
        let state_error = |source: std::io::Error| DaemonError::State {
            machine: id.clone(),
            dir: ctx.state_dir.clone().unwrap_or_default(),
            source,
        };
        let drive = pipeline.settings().machine.drive_name.clone();
        let mut persist = Persist::open(ctx.state_dir.as_deref(), &id, &drive, ctx.history_len)
            .map_err(state_error)?;
        let restore = persist
            .restore(&mut pipeline, metrics)
            .map_err(state_error)?;
        let commission =
            Commissioning::open(ctx.state_dir.as_deref(), &mut pipeline, metrics, now_ns())
                .map_err(|e| DaemonError::Commissioning(e.to_string()))?;
        let shared = Arc::new(Mutex::new(Shared {
            status: Status::default(),
            history: restore.history,
        }));
        let heartbeat = feed.register(id.clone());
        for q in ["spectrum", "alarm", "control"] {
            metrics.queue_dropped.with_label_values(&[&id, q]);
        }
        metrics
            .acknowledgements
            .with_label_values(&[&id, "accepted"]);
        let mut worker = Worker {
            pipeline,
            index,
            inlets: Inlets {
                events,
                control: ctl_rx,
            },
            shared: Arc::clone(&shared),
            heartbeat,
            ctx: ctx.clone(),
            load: Load::default(),
            failures: Failures::default(),
            failed: false,
            persist,
            commission,
            reload_refused: String::new(),
            seen: Seen::default(),
        };
        for a in restore.republish {
            worker.queue_alarm(a, Instant::now());
        }
        worker.publish_status(now_ns());
        let thread = std::thread::Builder::new()
            .name(format!("cyclomon-{id}"))
            .spawn(move || worker.run())
            .map_err(DaemonError::Thread)?;
        Ok(Self {
            id,
            control: ctl_tx,
            shared,
            thread: Some(thread),
        })
    }
}

/// A pipeline's running counts (estimator windows, failed ones, backlog samples
/// dropped, synchronous-average tests of the pin, lobe and roller families) as last seen, and their totals since start: a rebuilt pipeline counts from 0
/// again, the metrics go on.
#[derive(Debug, Default)]
struct Seen {
    last: [u64; 6],
    total: [u64; 6],
}

impl Seen {
    /// Takes the pipeline's counts now; whether any changed.
    fn update(&mut self, now: [u64; 6]) -> bool {
        let mut changed = false;
        for ((n, last), total) in now.iter().zip(&mut self.last).zip(&mut self.total) {
            // Fewer than before: a rebuilt pipeline, counting from 0.
            let base = if *n < *last { 0 } else { *last };
            changed |= *n != *last;
            *total += n - base;
            *last = *n;
        }
        changed
    }
}

/// One machine's worker thread.
struct Worker {
    pipeline: MachinePipeline,
    /// The machine's place in the configuration (where the calibration thread sends back).
    index: usize,
    inlets: Inlets,
    shared: Arc<Mutex<Shared>>,
    heartbeat: Heartbeat,
    ctx: WorkerContext,
    load: Load,
    failures: Failures,
    /// Given up after repeated failures: data are discarded.
    failed: bool,
    /// The machine's state file.
    persist: Persist,
    /// Commissioning (`machines.ID.learn`), if configured.
    commission: Option<Commissioning>,
    /// The pipeline's running counts as last put in the metrics.
    seen: Seen,
    /// The last refused reload's reason (empty once a reload is applied).
    reload_refused: String,
}

/// When the pipeline failed, within the last [`FAILURE_WINDOW`].
#[derive(Debug, Default)]
struct Failures(VecDeque<Instant>);

impl Failures {
    /// Records a failure at `now`; whether it is the [`MAX_FAILURES`]th within the window.
    fn record(&mut self, now: Instant) -> bool {
        self.0.push_back(now);
        while self
            .0
            .front()
            .is_some_and(|t| now.duration_since(*t) > FAILURE_WINDOW)
        {
            self.0.pop_front();
        }
        self.0.len() >= MAX_FAILURES
    }
}

/// The text of a panic's payload.
fn panic_cause(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown cause".to_string())
}

impl Worker {
    /// Runs `f` on the pipeline, containing a panic (see the module docs); `None` if it
    /// panicked or the machine has been given up.
    fn guarded<R>(
        &mut self,
        out: &mut Outbox,
        f: impl FnOnce(&mut MachinePipeline, &mut Outbox) -> R,
    ) -> Option<R> {
        if self.failed {
            return None;
        }
        match catch_unwind(AssertUnwindSafe(|| f(&mut self.pipeline, &mut *out))) {
            Ok(r) => Some(r),
            Err(p) => {
                // What the failed call produced is not trusted.
                *out = Outbox::default();
                self.on_failure(&panic_cause(p.as_ref()), out);
                None
            }
        }
    }

    /// The pipeline panicked with `cause`: count, rebuild (or give up), report `not_ok`.
    fn on_failure(&mut self, cause: &str, out: &mut Outbox) {
        let id = self.pipeline.id().to_string();
        self.ctx
            .metrics
            .worker_failures
            .with_label_values(&[&id])
            .inc();
        let give_up = self.failures.record(Instant::now());
        let settings = self.pipeline.settings().clone();
        // Levels and latches carry over (a latch waits for its operator, whatever happened
        // to the analysis); should reading them panic too, the new pipeline starts clean.
        let sequence = self.pipeline.alarm_sequence();
        let saved = catch_unwind(AssertUnwindSafe(|| self.pipeline.saved_alarms())).ok();
        match MachinePipeline::new(settings) {
            Ok(mut p) => {
                p.start_clock(now_ns());
                match &saved {
                    Some(saved) => {
                        let kept = p.restore_alarms(saved, sequence);
                        tracing::info!(machine = %id, latched = kept.latched, "Alarm levels and latches carried over to the rebuilt pipeline.");
                    }
                    None => {
                        tracing::error!(machine = %id, "The alarm state could not be read after the failure: the rebuilt pipeline starts with no latches.");
                        p.continue_alarm_sequence(sequence);
                    }
                }
                // A learning machine still judges nothing (its settings hold the rest).
                if self
                    .commission
                    .as_ref()
                    .is_some_and(Commissioning::is_learning)
                {
                    p.set_judging(false);
                }
                self.pipeline = p;
            }
            Err(e) => {
                tracing::error!(machine = %id, error = %e, "The pipeline cannot be built again.");
            }
        }
        self.load = Load::default();
        // The fresh pipeline reports the fault (a panic here too is the end of it).
        let reported = catch_unwind(AssertUnwindSafe(|| {
            self.pipeline
                .report_fault(NotOkReason::InternalError, now_ns(), out)
        }));
        if give_up || reported.is_err() {
            self.failed = true;
            self.ctx.readiness.set_machine_failed(&id);
            tracing::error!(
                machine = %id,
                cause,
                failures = self.failures.0.len(),
                "Machine pipeline failed again: given up, the machine stays not_ok (internal_error) and its data are discarded until the daemon is restarted."
            );
        } else {
            tracing::error!(machine = %id, cause, "Machine pipeline failed: restarted from its settings (alarm history, levels and latches kept).");
        }
        // The status now; the not_ok transition in `out` goes out with the flush.
        self.publish_status(now_ns());
    }

    fn run(mut self) {
        let mut out = Outbox::default();
        self.pipeline.start_clock(now_ns());
        let mut last_tick = Instant::now();
        loop {
            self.heartbeat.beat();
            while let Ok(c) = self.inlets.control.try_recv() {
                self.on_control(c, &mut out);
            }
            match self.inlets.events.recv_timeout(TICK) {
                Ok(ev) => {
                    let caused_at = Instant::now();
                    self.guarded(&mut out, |p, out| p.handle(ev, now_ns(), out));
                    self.load.busy += caused_at.elapsed();
                    self.flush(&mut out, caused_at);
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            if last_tick.elapsed() >= TICK {
                last_tick = Instant::now();
                self.guarded(&mut out, |p, out| p.tick(now_ns(), out));
                self.flush(&mut out, last_tick);
                self.persist.on_tick(&self.pipeline, &self.ctx.metrics);
                if let Some(c) = self.commission.as_mut() {
                    c.on_tick();
                }
            }
        }
        // Shutting down: the queue is drained (disconnected only once empty).
        while let Ok(c) = self.inlets.control.try_recv() {
            self.on_control(c, &mut out);
        }
        self.flush(&mut out, Instant::now());
        self.persist
            .finish(&self.pipeline, &self.ctx.metrics, STATE_FINISH_WAIT);
        if let Some(c) = self.commission.as_mut() {
            c.finish();
        }
        self.publish_status(now_ns());
        tracing::info!(machine = %self.pipeline.id(), blocks = self.pipeline.blocks(), state = ?self.persist.path(), "Worker finished.");
        self.heartbeat.retire();
    }

    fn on_control(&mut self, c: Control, out: &mut Outbox) {
        let id = self.pipeline.id().to_string();
        match c {
            Control::Calibrated(outcome) => {
                let ok = outcome.result.is_ok();
                match self.pipeline.complete(outcome) {
                    Ok(()) if ok => self
                        .ctx
                        .metrics
                        .calibrations
                        .with_label_values(&[&id])
                        .inc(),
                    Ok(()) => {}
                    Err(e) => tracing::warn!(machine = %id, error = %e, "Calibration not used."),
                }
                self.publish_status(now_ns());
            }
            Control::Ack {
                indicator,
                who,
                reply,
            } => {
                let r = self
                    .pipeline
                    .acknowledge(indicator.as_deref(), &who, now_ns(), out);
                let (result, outcome) = match r {
                    Ok(cleared) => (
                        AcknowledgementResult {
                            cleared,
                            error: String::new(),
                        },
                        "accepted",
                    ),
                    Err(e) => (
                        AcknowledgementResult {
                            cleared: vec![],
                            error: e.to_string(),
                        },
                        "unknown_indicator",
                    ),
                };
                self.ctx
                    .metrics
                    .acknowledgements
                    .with_label_values(&[&id, outcome])
                    .inc();
                if result.error.is_empty() {
                    tracing::info!(machine = %id, operator = %who, indicator = ?indicator, cleared = ?result.cleared, "Acknowledgement accepted.");
                } else {
                    tracing::warn!(machine = %id, operator = %who, indicator = ?indicator, outcome, error = %result.error, "Acknowledgement refused.");
                }
                self.flush(out, Instant::now());
                if let Some(tx) = reply {
                    let _ = tx.send(result);
                }
            }
            Control::Reload(ps) => {
                // A commissioning machine keeps its learned file, or keeps learning.
                let (ps, judging) = match self.commission.as_mut() {
                    Some(c) => c.on_reload(*ps),
                    None => (*ps, true),
                };
                let r = if judging && ps.machine.calibration.is_some() {
                    self.pipeline.use_settings_judging(&ps)
                } else {
                    self.pipeline.reload(&ps)
                };
                match r {
                    Ok(()) => {
                        tracing::info!(machine = %id, calibration = ?ps.machine.calibration.as_ref().map(|f| f.id.clone()), "Settings reloaded; alarm state kept.");
                        self.reload_refused.clear();
                    }
                    Err(e) => {
                        tracing::error!(machine = %id, error = %e, "Reload refused; the settings and calibration in force stay.");
                        self.reload_refused = e.to_string();
                    }
                }
                self.publish_status(now_ns());
            }
            Control::ReloadRefused(reason) => {
                self.reload_refused = reason;
                self.publish_status(now_ns());
            }
        }
    }

    /// Publishes and records what the pipeline produced.
    fn flush(&mut self, out: &mut Outbox, caused_at: Instant) {
        self.sync_estimator();
        if out.is_empty() {
            return;
        }
        let id = self.pipeline.id().to_string();
        for n in out.notes.drain(..) {
            tracing::warn!(machine = %id, "{n}");
        }
        for (job, source) in out.jobs.drain(..) {
            let j = CalJob {
                machine: self.index,
                job,
                source,
            };
            match self.ctx.calibration.try_send(j) {
                Ok(()) => {}
                Err(TrySendError::Full(j)) | Err(TrySendError::Disconnected(j)) => {
                    // Never lose a job: run it here (this machine waits, the others go on).
                    let outcome = j.job.run(j.source.as_ref());
                    let ok = outcome.result.is_ok();
                    if self.pipeline.complete(outcome).is_ok() && ok {
                        self.ctx
                            .metrics
                            .calibrations
                            .with_label_values(&[&id])
                            .inc();
                    }
                }
            }
        }
        let alarms: Vec<AlarmRecord> = out.alarms.drain(..).collect();
        let blocks: Vec<BlockRecord> = out.blocks.drain(..).collect();
        // The state file first: nothing of these alarms is shown or published before it
        // holds them (persist.rs: no sequence number lost or given twice after a crash).
        let protos: Vec<Alarm> = alarms.iter().map(Alarm::from).collect();
        if !protos.is_empty() {
            self.persist
                .record(&protos, &self.pipeline, &self.ctx.metrics);
        }
        // The status next: a client that asks for it on receiving an alarm must see the
        // state the alarm announced (the pipeline is already there).
        if !blocks.is_empty() || !alarms.is_empty() {
            self.publish_status(now_ns());
        }
        // Then the alarms: encoding the block's spectra must not delay them.
        for (a, proto) in alarms.iter().zip(protos) {
            self.on_alarm(a, proto, caused_at);
        }
        for b in &blocks {
            self.on_block(b);
        }
        // Commissioning: the blocks' healthy values; the switch once it is done.
        let mut switches = Vec::new();
        if let Some(c) = self.commission.as_mut() {
            for b in &blocks {
                if let Some(sw) = c.on_block(b, &mut self.pipeline, &self.ctx.metrics, now_ns()) {
                    switches.push(sw);
                }
            }
            if !blocks.is_empty() {
                self.publish_status(now_ns());
            }
        }
        for sw in switches {
            self.announce_switch(sw);
        }
    }

    /// The machine now judges against its learned calibration: a log line, the status, and
    /// an event on its alarm topic (indicator `machine`, reason `calibrated`, the file's id;
    /// kept in the state file and the history like an acknowledgement event).
    fn announce_switch(&mut self, sw: Switch) {
        let id = self.pipeline.id().to_string();
        tracing::info!(
            machine = %id,
            calibration_id = %sw.id,
            file = %sw.path.display(),
            blocks = sw.blocks,
            bins = sw.bins,
            elapsed_hours = sw.elapsed_hours,
            "Commissioning finished: calibration learned and written; the machine is judged against it from now on."
        );
        let record = self.pipeline.machine_event(&sw.id, now_ns());
        let mut alarm = Alarm::from(&record);
        alarm.reason = CALIBRATED.to_string();
        self.persist.record(
            std::slice::from_ref(&alarm),
            &self.pipeline,
            &self.ctx.metrics,
        );
        self.publish_status(now_ns());
        {
            let mut s = lock(&self.shared);
            s.history.push_back(alarm.clone());
            while s.history.len() > self.ctx.history_len {
                s.history.pop_front();
            }
        }
        self.queue_alarm(alarm, Instant::now());
    }

    fn on_block(&mut self, b: &BlockRecord) {
        let id = self.pipeline.id().to_string();
        let (busy_s, span_s) = self.load.block_done(b);
        let m = &self.ctx.metrics;
        m.observe_block(&id, busy_s, span_s);
        m.shaft_speed.with_label_values(&[&id]).set(b.speed_hz);
        if let Some(e) = b.efficiency.filter(|e| e.measured.is_finite()) {
            m.efficiency.with_label_values(&[&id]).set(e.measured);
        }
        for i in &b.indicators {
            if i.value.is_finite() {
                m.indicator_value
                    .with_label_values(&[&id, &i.name])
                    .set(i.value);
            }
            if i.alert.is_finite() && i.danger.is_finite() {
                m.indicator_threshold
                    .with_label_values(&[&id, &i.name, "alert"])
                    .set(i.alert);
                m.indicator_threshold
                    .with_label_values(&[&id, &i.name, "danger"])
                    .set(i.danger);
            }
            if let Some(v) = Level::from(i.level).gauge_value() {
                m.alarm_level.with_label_values(&[&id, &i.name]).set(v);
            }
        }
        self.put_spectrum(
            &self.ctx.outlets.indicator,
            self.ctx.topics.indicators(&id),
            indicator_set(&id, b).encode_to_vec(),
            names::INDICATOR_SET,
        );
        for s in order_spectra(&id, b) {
            self.put_spectrum(
                &self.ctx.outlets.spectrum,
                self.ctx.topics.spectrum(&id),
                s.encode_to_vec(),
                names::ORDER_SPECTRUM,
            );
        }
    }

    /// Queues a spectrum or an indicator set; a full queue drops it and counts the drop.
    fn put_spectrum(
        &self,
        queue: &tokio::sync::mpsc::Sender<OutgoingPut>,
        key: String,
        bytes: Vec<u8>,
        schema: &str,
    ) {
        let put = OutgoingPut {
            key,
            payload: bytes,
            encoding: protobuf_encoding(schema),
        };
        if queue.try_send(put).is_err() {
            self.ctx
                .metrics
                .queue_dropped
                .with_label_values(&[self.pipeline.id(), "spectrum"])
                .inc();
        }
    }

    fn on_alarm(&mut self, a: &AlarmRecord, alarm: Alarm, caused_at: Instant) {
        tracing::info!(
            machine = %a.machine,
            indicator = %a.indicator,
            level = a.level.as_str(),
            previous = a.previous_level.as_str(),
            value = a.value,
            alert = a.alert,
            reason = ?a.reason,
            "Alarm."
        );
        {
            let mut s = lock(&self.shared);
            s.history.push_back(alarm.clone());
            while s.history.len() > self.ctx.history_len {
                s.history.pop_front();
            }
        }
        self.queue_alarm(alarm, caused_at);
    }

    /// Hands an alarm to the publisher; a full queue is counted and logged.
    fn queue_alarm(&mut self, alarm: Alarm, caused_at: Instant) {
        let id = self.pipeline.id().to_string();
        self.persist.queued(alarm.alarm_sequence);
        let o = OutgoingAlarm {
            key: self.ctx.topics.alarm(&id),
            alarm,
            caused_at,
            confirmed: Some(self.persist.confirmed()),
        };
        if let Err(e) = self.ctx.outlets.alarm.try_send(o) {
            self.ctx
                .metrics
                .queue_dropped
                .with_label_values(&[&id, "alarm"])
                .inc();
            tracing::error!(machine = %id, error = %e, "Alarm queue full: alarm not published (it is in the history).");
        }
    }

    /// A tacholess machine's estimator ran a window: its metrics, and the status (which
    /// otherwise changes only with blocks and alarms). Also the backlog drop and the
    /// localisation test counters.
    fn sync_estimator(&mut self) {
        let t = self.pipeline.tacholess_status();
        let tests = self.pipeline.localisation_tests();
        let now = [
            t.map_or(0, |t| t.estimates),
            t.map_or(0, |t| t.failures),
            self.pipeline.backlog_dropped(),
            tests[0].1,
            tests[1].1,
            tests[2].1,
        ];
        let estimated = now[0] != self.seen.last[0];
        if !self.seen.update(now) {
            return;
        }
        let id = self.pipeline.id().to_string();
        let m = &self.ctx.metrics;
        m.set_backlog_dropped(&id, self.seen.total[2]);
        for (i, (family, _)) in tests.iter().enumerate() {
            m.set_localisation_tests(&id, family.as_str(), self.seen.total[3 + i]);
        }
        if let Some(t) = t.filter(|_| estimated) {
            let totals = crate::pipeline::tacholess::TacholessStatus {
                estimates: self.seen.total[0],
                failures: self.seen.total[1],
                ..t.clone()
            };
            m.set_tacholess(&id, &totals);
            self.publish_status(now_ns());
        }
    }

    fn publish_status(&mut self, now: i64) {
        let st = self.pipeline.status_record();
        self.ctx
            .metrics
            .set_machine_state(&st.machine, st.level.as_str());
        let mut status = status_message(&st, &self.ctx.instance, now);
        status.state = Some(self.persist.info.clone());
        status.commissioning = self.commission.as_ref().map(Commissioning::info);
        status.reload_refused = self.reload_refused.clone();
        lock(&self.shared).status = status;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_failures_within_a_minute_give_a_machine_up_spread_ones_do_not() {
        let t0 = Instant::now();
        let mut f = Failures::default();
        assert!(!f.record(t0));
        assert!(!f.record(t0 + Duration::from_secs(50)));
        // The first is out of the window by now: two within the minute.
        assert!(!f.record(t0 + Duration::from_secs(70)));
        assert!(f.record(t0 + Duration::from_secs(80)));
    }

    #[test]
    fn the_cause_of_a_panic_is_its_message() {
        let p = std::panic::catch_unwind(|| panic!("index {} out of range", 7)).unwrap_err();
        assert_eq!(panic_cause(p.as_ref()), "index 7 out of range");
        let p = std::panic::catch_unwind(|| panic!("plain")).unwrap_err();
        assert_eq!(panic_cause(p.as_ref()), "plain");
    }
}
