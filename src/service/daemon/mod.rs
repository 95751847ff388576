//! The daemon: one Zenoh session, the ingest subscribers, one worker thread per
//! machine running its [`MachinePipeline`], a calibration thread, the alarm and
//! spectrum publishers, the status / history / acknowledgement queryables, the
//! liveliness token and the metrics server (docs/reference.md §1, §5–§8).
//!
//! ```text
//! Zenoh callback ── Ingest (decode, check, count) ──▶ bounded queue per machine
//!                                                        │ (std mpsc, worker thread)
//!   calibration thread ◀── jobs ── MachinePipeline ──────┤
//!          └── outcomes ──▶ control queue (bounded) ─────┘
//!   alarms ──▶ alarm queue (bounded) ──▶ publisher task: advanced put (cache, heartbeat), Block, InteractiveHigh
//!   spectra, indicator sets ──▶ spectrum queues (bounded) ──▶ put, Drop
//!   status / history ──▶ shared snapshot ◀── queryables
//! ```
//!
//! No DSP or model work ever runs on the async runtime: the Zenoh callbacks only
//! decode and `try_send`, the workers and the calibration thread are plain OS threads.
//! Every queue is bounded and counts what it drops
//! (`cyclomon_queue_dropped_total{machine, queue}` with `queue` = `ingest`,
//! `spectrum`, `alarm`, `control`). An alarm that finds its queue full is still in the
//! history queryable and the status; the drop is counted and logged. The daemon only
//! converts (with [`crate::service::convert`]) and publishes: what a block or an alarm
//! is, is the pipeline's ([`crate::pipeline`]).
//!
//! | file | what it holds |
//! |------|---------------|
//! | `mod.rs` | [`Daemon`]: start-up step by step, reload, shutdown |
//! | `worker.rs` | a machine's worker thread and its handle: pipeline in; alarms, spectra, status, metrics out |
//! | `calibration.rs` | the start-up model check and the calibration thread |
//! | `commission.rs` | commissioning (`machines.ID.learn`): healthy blocks collected, progress kept, the learned calibration written and switched to |
//! | `persist.rs` | a machine's state file from the worker's side: restore at start, write before an alarm is shown or published |
//! | `publishers.rs` | the alarm, spectrum and indicator-set publisher tasks and their queues |
//! | `queryables.rs` | status, alarm history and acknowledgement (put and query) |
//!
//! Start-up ([`Daemon::start`]): pipelines, metrics server, session, publishers, ingest
//! queues, calibration thread, start-up calibration, workers, queryables, sensor
//! subscribers, liveliness token; `/readyz` is ready once the session is open, the
//! start-up calibration passed and the sensor subscribers are declared.
//!
//! Shutdown ([`Daemon::shutdown`]): the subscribers are undeclared, each worker
//! handles what is already in its queue and publishes its final status, the alarm
//! queue is flushed, the queryables and the liveliness token go, the session is
//! closed — all within the grace time.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use zenoh::Session;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::Queryable;

mod calibration;
mod commission;
mod persist;
mod publishers;
mod queryables;
mod worker;

use calibration::{CalibrationThread, Controls, startup_calibration};
use publishers::Publishers;
pub use publishers::{OutgoingAlarm, OutgoingPut};
pub use queryables::parse_ack;
use queryables::{Answers, declare_queryables};
use worker::{Control, MachineHandle, WorkerContext, lock};

use super::config::Settings;
use super::http::{HttpError, MetricsServer};
use super::ingest::{Ingest, MachineQueue};
use super::keys::Topics;
use super::metrics::{Metrics, MetricsError, Readiness};
use super::notify::WatchdogFeed;
use super::proto::{Alarm, Status};
use super::session::{self, SessionError};
use crate::error::{Classify, ExitCode};
use crate::monitor::SettingsError;
use crate::pipeline::MachinePipeline;

/// How often a worker wakes without data (timeouts, control messages, heartbeat).
const TICK: Duration = Duration::from_millis(100);

/// Why the daemon could not start or run.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Http(#[from] HttpError),
    #[error("metrics registry: {0}")]
    Metrics(#[from] MetricsError),
    #[error("machines.{machine}: {source}")]
    Settings {
        machine: String,
        source: SettingsError,
    },
    #[error("the model cannot calibrate machine {machine}: {message}")]
    Model { machine: String, message: String },
    #[error("cannot start a thread: {0}")]
    Thread(std::io::Error),
    #[error(
        "state.dir = {}: cannot keep the state of machine {machine} there: {source}; give a directory the daemon may create and write (or \"none\" to keep no state)",
        dir.display()
    )]
    State {
        machine: String,
        dir: PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Commissioning(String),
}

impl Classify for DaemonError {
    fn exit_code(&self) -> ExitCode {
        match self {
            Self::Session(e) => e.exit_code(),
            Self::Http(e) => e.exit_code(),
            Self::Settings { .. }
            | Self::Model { .. }
            | Self::State { .. }
            | Self::Commissioning(_) => ExitCode::Usage,
            Self::Metrics(_) | Self::Thread(_) => ExitCode::Runtime,
        }
    }
}

/// The metrics server task (none when `metrics.enabled` is false).
#[derive(Default)]
struct MetricsHttp {
    /// The address actually bound.
    addr: Option<SocketAddr>,
    stop: Option<tokio::sync::watch::Sender<bool>>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl MetricsHttp {
    /// Tells the server to stop and gives it 2 s.
    async fn stop(&mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(true);
        }
        if let Some(t) = self.task.take() {
            let _ = tokio::time::timeout(Duration::from_secs(2), t).await;
        }
    }
}

/// Options of a daemon run besides the settings.
#[derive(Debug, Clone, Default)]
pub struct DaemonOptions {
    /// Where the settings came from (logged, and re-read on reload by the caller).
    pub config_path: Option<PathBuf>,
    /// Serve metrics on this address instead of `metrics.bind` (tests: port 0).
    pub metrics_bind: Option<SocketAddr>,
}

/// A running daemon.
pub struct Daemon {
    settings: Settings,
    session: Session,
    metrics: Arc<Metrics>,
    readiness: Arc<Readiness>,
    http: MetricsHttp,
    ingest: Option<Arc<Ingest>>,
    subscribers: Vec<Subscriber<()>>,
    ack_subscribers: Vec<Subscriber<()>>,
    queryables: Vec<Queryable<()>>,
    token: Option<LivelinessToken>,
    machines: Vec<MachineHandle>,
    calibration: Option<CalibrationThread>,
    publishers: Publishers,
    feed: WatchdogFeed,
}

impl Daemon {
    /// Starts everything; returns once the session is open, the subscriptions and
    /// queryables are declared and every machine's model has passed its start-up
    /// calibration (so `/readyz` is ready and READY=1 may be sent).
    pub async fn start(settings: Settings, opts: DaemonOptions) -> Result<Self, DaemonError> {
        let feed = WatchdogFeed::new();
        let metrics = Arc::new(Metrics::new()?);
        let readiness = Arc::new(Readiness::default());
        let topics = Topics::new(settings.zenoh.prefix.clone());

        let pipelines = build_pipelines(&settings)?;
        let http = start_metrics_server(&settings, &opts, &metrics, &readiness).await?;
        let session = open_session(&settings, &readiness).await?;
        let (publishers, outlets) = Publishers::start(&session, &settings, &metrics)?;
        let (ingest, queues) = Ingest::new(&settings, Arc::clone(&metrics));
        let (calibration, controls) = CalibrationThread::start(&settings, &metrics, &feed)?;
        startup_calibration(&settings, &pipelines, &metrics, &readiness).await?;
        let context = WorkerContext::new(
            &settings,
            &metrics,
            &readiness,
            &topics,
            outlets,
            calibration.jobs(),
            state_dir(&settings),
        );
        let machines = start_workers(pipelines, queues, &context, &feed, &controls)?;
        let encoding = settings.zenoh.alarm_encoding;
        let Answers {
            queryables,
            ack_subscribers,
        } = declare_queryables(&session, &topics, &machines, &metrics, encoding, &ingest).await?;
        let subscribers = declare_ingest(&ingest, &session, &readiness).await?;
        let token = declare_liveliness(&session, &topics, &settings.zenoh.instance).await?;
        tracing::info!(
            instance = %settings.zenoh.instance,
            metrics = ?http.addr,
            config = ?opts.config_path,
            "cyclomon is ready."
        );
        Ok(Self {
            settings,
            session,
            metrics,
            readiness,
            http,
            ingest: Some(ingest),
            subscribers,
            ack_subscribers,
            queryables,
            token: Some(token),
            machines,
            calibration: Some(calibration),
            publishers,
            feed,
        })
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    pub fn metrics(&self) -> &Arc<Metrics> {
        &self.metrics
    }

    pub fn readiness(&self) -> &Arc<Readiness> {
        &self.readiness
    }

    /// The metrics server's address, if it serves.
    pub fn metrics_addr(&self) -> Option<SocketAddr> {
        self.http.addr
    }

    /// Every alarm as it is published (for `demo`; a slow reader loses the oldest).
    pub fn subscribe_alarms(&self) -> tokio::sync::broadcast::Receiver<Alarm> {
        self.publishers.subscribe_alarms()
    }

    /// The machines' current status.
    pub fn status(&self) -> Vec<Status> {
        self.machines
            .iter()
            .map(|m| lock(&m.shared).status.clone())
            .collect()
    }

    /// The heartbeats of the worker and calibration threads (for the systemd watchdog:
    /// a wedged worker stops beating).
    pub fn watchdog_feed(&self) -> &WatchdogFeed {
        &self.feed
    }

    /// Machine ids, in configuration order.
    pub fn machine_ids(&self) -> Vec<String> {
        self.machines.iter().map(|m| m.id.clone()).collect()
    }

    /// New settings in place (SIGHUP): thresholds, alarm settings, torque and speed
    /// window of every machine change without losing alarm state; every calibration is
    /// made again. Settings that need a restart (Zenoh, metrics, the set of machines
    /// and their streams, the analysis) are reported in the returned list and not applied.
    /// A machine whose new settings are invalid fails the whole reload, and nothing changes.
    pub fn reload(&mut self, new: Settings) -> Result<Vec<String>, DaemonError> {
        let mut ignored = Vec::new();
        if new.zenoh != self.settings.zenoh {
            ignored.push("[zenoh]".to_string());
        }
        if new.metrics != self.settings.metrics {
            ignored.push("[metrics]".to_string());
        }
        if new.analysis != self.settings.analysis {
            ignored.push("[analysis]".to_string());
        }
        if new.queues != self.settings.queues || new.ingest != self.settings.ingest {
            ignored.push("[queues]/[ingest]".to_string());
        }
        if new.publish != self.settings.publish {
            ignored.push("[publish]".to_string());
        }
        let mut updates = Vec::new();
        for m in &self.machines {
            let Some(nm) = new.machine(&m.id) else {
                ignored.push(format!("machines.{} (removed)", m.id));
                continue;
            };
            let old = self.settings.machine(&m.id);
            if old.is_some_and(|o| {
                o.drive != nm.drive
                    || o.accel_channels != nm.accel_channels
                    || o.angle_source != nm.angle_source
                    || o.pin_fault_discs != nm.pin_fault_discs
            }) {
                ignored.push(format!("machines.{} (drive or streams)", m.id));
            }
            // The indicator set is fixed at start: efficiency monitoring on or off needs a
            // restart (its limits and load apply in place).
            if old.is_some_and(|o| o.efficiency.is_some() != nm.efficiency.is_some()) {
                ignored.push(format!("machines.{}.efficiency (added or removed)", m.id));
            }
            // Commissioning begins or ends with a start (its files are opened then).
            if old.is_some_and(|o| o.learn.is_some() != nm.learn.is_some()) {
                ignored.push(format!("machines.{}.learn (added or removed)", m.id));
            }
            let ps = new.pipeline(nm).map_err(|source| DaemonError::Settings {
                machine: m.id.clone(),
                source,
            })?;
            updates.push((m.control.clone(), ps));
        }
        for nm in &new.machines {
            if !self.machines.iter().any(|m| m.id == nm.id) {
                ignored.push(format!("machines.{} (added)", nm.id));
            }
        }
        for (ctl, ps) in updates {
            let _ = ctl.send(Control::Reload(Box::new(ps)));
        }
        // Take what was applied; keep what needs a restart.
        let old = std::mem::replace(&mut self.settings, new);
        self.settings.zenoh = old.zenoh;
        self.settings.metrics = old.metrics;
        self.settings.analysis = old.analysis;
        self.settings.queues = old.queues;
        self.settings.publish = old.publish;
        self.settings.ingest = old.ingest;
        self.settings.machines = old.machines;
        Ok(ignored)
    }

    /// A reload was refused before it reached the machines (the new file does not
    /// validate, e.g. a bad calibration file): every machine's status says so, with the
    /// reason, until a reload is applied. The settings in force stay.
    pub fn reload_refused(&self, reason: &str) {
        for m in &self.machines {
            let _ = m
                .control
                .try_send(Control::ReloadRefused(reason.to_string()));
        }
    }

    /// Stops within `grace`: see the module docs. Returns whether everything stopped in time.
    pub async fn shutdown(mut self, grace: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + grace;
        tracing::info!("Stopping: no new data; finishing what is queued.");
        // 1. No new data: undeclare the sensor subscribers and drop the ingest senders.
        for s in self.subscribers.drain(..) {
            let _ = s.undeclare().await;
        }
        for s in self.ack_subscribers.drain(..) {
            let _ = s.undeclare().await;
        }
        self.ingest = None;
        // 2. Workers finish their queues and publish their final status.
        let mut in_time = true;
        for m in &mut self.machines {
            if let Some(t) = m.thread.take() {
                let left = deadline.saturating_duration_since(tokio::time::Instant::now());
                let joined =
                    tokio::time::timeout(left, tokio::task::spawn_blocking(move || t.join())).await;
                if joined.is_err() {
                    tracing::warn!(machine = %m.id, "Worker did not finish within the grace time.");
                    in_time = false;
                }
            }
        }
        // 3. Calibration thread: its queue closes with the workers' senders.
        if let Some(c) = self.calibration.take() {
            c.stop(deadline).await;
        }
        // 4. Flush the alarm queue, then the indicator sets and the spectra.
        if !self.publishers.flush(deadline).await {
            in_time = false;
        }
        // 5. Queryables, token, session, metrics server.
        for q in self.queryables.drain(..) {
            let _ = q.undeclare().await;
        }
        if let Some(t) = self.token.take() {
            let _ = t.undeclare().await;
        }
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        if tokio::time::timeout(left.max(Duration::from_millis(500)), self.session.close())
            .await
            .is_err()
        {
            in_time = false;
        }
        self.http.stop().await;
        tracing::info!(in_time, "Stopped.");
        in_time
    }
}

fn transport(what: &'static str, key: &str, e: impl std::fmt::Display) -> DaemonError {
    DaemonError::Session(SessionError::Transport {
        what,
        key: key.to_string(),
        detail: e.to_string(),
    })
}

/// Where the machines' state is kept: `state.dir`, or the service manager's
/// `$STATE_DIRECTORY`; `None` (said in the log) when neither.
fn state_dir(settings: &Settings) -> Option<PathBuf> {
    let from_env = std::env::var_os("STATE_DIRECTORY");
    let dir = settings.state.resolve(from_env.as_deref());
    match &dir {
        Some(d) => {
            tracing::info!(dir = %d.display(), "Alarm state is kept in the state directory (history, latches, acknowledgements, sequence).")
        }
        None => tracing::warn!(
            "Alarm state is not persisted (state.dir is \"none\", or \"\" without STATE_DIRECTORY): a restart loses the alarm history, the latches and the alarm sequence."
        ),
    }
    dir
}

/// The machines' pipelines, first of all: a machine whose settings do not work fails the
/// start before anything runs.
fn build_pipelines(settings: &Settings) -> Result<Vec<MachinePipeline>, DaemonError> {
    let mut pipelines = Vec::new();
    for m in &settings.machines {
        let ps = settings
            .pipeline(m)
            .map_err(|source| DaemonError::Settings {
                machine: m.id.clone(),
                source,
            })?;
        let p = MachinePipeline::new(ps).map_err(|source| DaemonError::Settings {
            machine: m.id.clone(),
            source,
        })?;
        // What it cannot judge (also in its status): it judges the rest.
        for w in p.warnings() {
            tracing::warn!(machine = %m.id, "{w}");
        }
        pipelines.push(p);
    }
    Ok(pipelines)
}

/// The metrics server, on `opts.metrics_bind` or `metrics.bind`: a port in use fails the
/// start.
async fn start_metrics_server(
    settings: &Settings,
    opts: &DaemonOptions,
    metrics: &Arc<Metrics>,
    readiness: &Arc<Readiness>,
) -> Result<MetricsHttp, DaemonError> {
    if !settings.metrics.enabled {
        return Ok(MetricsHttp::default());
    }
    let addr = opts.metrics_bind.unwrap_or(settings.metrics.bind);
    let server = MetricsServer::bind(addr, Arc::clone(metrics), Arc::clone(readiness)).await?;
    let local = server.local_addr();
    let (tx, mut rx) = tokio::sync::watch::channel(false);
    let task = tokio::spawn(async move {
        let stop = async move {
            while !*rx.borrow() {
                if rx.changed().await.is_err() {
                    break;
                }
            }
        };
        if let Err(e) = server.serve(stop).await {
            tracing::error!(error = %e, "Metrics server stopped.");
        }
    });
    Ok(MetricsHttp {
        addr: local,
        stop: Some(tx),
        task: Some(task),
    })
}

/// The daemon's Zenoh session ([`session::daemon_config`]).
async fn open_session(settings: &Settings, readiness: &Readiness) -> Result<Session, DaemonError> {
    let zcfg = session::daemon_config(&settings.zenoh)?;
    let session = session::open(zcfg).await?;
    readiness.set_session_open();
    tracing::info!(
        zid = %session.zid(),
        prefix = %settings.zenoh.prefix,
        machines = settings.machines.len(),
        "Zenoh session open."
    );
    Ok(session)
}

/// One worker thread per machine that has an ingest queue, in configuration order; each
/// control queue goes to `controls` for the calibration thread.
fn start_workers(
    pipelines: Vec<MachinePipeline>,
    queues: Vec<MachineQueue>,
    context: &WorkerContext,
    feed: &WatchdogFeed,
    controls: &Controls,
) -> Result<Vec<MachineHandle>, DaemonError> {
    let mut machines = Vec::new();
    let mut queues: Vec<Option<MachineQueue>> = queues.into_iter().map(Some).collect();
    for p in pipelines {
        let queue = queues
            .iter_mut()
            .find(|q| q.as_ref().is_some_and(|q| q.machine == p.id()))
            .and_then(Option::take);
        let Some(queue) = queue else {
            continue;
        };
        let m = MachineHandle::start(p, machines.len(), queue.events, context, feed)?;
        controls.push(m.control.clone());
        machines.push(m);
    }
    Ok(machines)
}

/// The sensor subscribers ([`Ingest::declare_subscribers`]), declared last but for the
/// token: data flows only once everything downstream is in place.
async fn declare_ingest(
    ingest: &Arc<Ingest>,
    session: &Session,
    readiness: &Readiness,
) -> Result<Vec<Subscriber<()>>, DaemonError> {
    let subscribers = ingest.declare_subscribers(session).await?;
    readiness.set_subscriptions_declared();
    Ok(subscribers)
}

/// The liveliness token of this instance, `{prefix}/@daemon/{instance}/{zid}`: the daemon
/// is there, and this session is it (clients match senders against the zid, issue 13.3).
async fn declare_liveliness(
    session: &Session,
    topics: &Topics,
    instance: &str,
) -> Result<LivelinessToken, DaemonError> {
    let token_key = topics.liveliness(instance, &session.zid().to_string());
    session
        .liveliness()
        .declare_token(token_key.as_str())
        .await
        .map_err(|e| transport("declare_token", &token_key, e))
}
