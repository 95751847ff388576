//! A machine's state across restarts, as its worker keeps it ([`crate::service::state`]
//! holds the file format and the atomic store).
//!
//! **Order.** The worker writes the state file *before* an alarm is visible anywhere: the
//! history queryable, the status and the alarm publisher get the alarms of a pipeline call
//! only once the file that holds them (history, sequence, levels and latches) is on disk;
//! an acknowledgement is answered only after its records are written. So after a SIGKILL
//! at any instant:
//!
//! * killed before the rename: nothing of that call was shown or published; the restart
//!   takes the previous state and numbers the next alarm after the last one written —
//!   no sequence number is skipped, none is given twice;
//! * killed after the rename: the alarms are in the file; those the publisher had not
//!   confirmed (`published_through`, written with every state and also after a
//!   confirmation that came later) are published again at start, with their original
//!   `alarm_sequence`. A subscriber may thus see an alarm of the last moments before a
//!   crash twice, never with two numbers, and never misses one: drop an alarm whose
//!   `alarm_sequence` is not above the last one seen for the machine.
//!
//! A write that fails (disk full, permissions changed) is logged, counted
//! (`cyclomon_state_writes_total{outcome="failed"}`) and shown in the status; the alarm
//! still goes out, and the next write tries again.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::pipeline::MachinePipeline;
use crate::service::clock::now_ns;
use crate::service::metrics::Metrics;
use crate::service::proto::{Alarm, AlarmJson, StateInfo};
use crate::service::state::{Loaded, MachineState, StateStore};

/// Least time between two log lines about failed writes of one machine.
const WRITE_ERROR_LOG_INTERVAL: Duration = Duration::from_secs(60);

/// What a worker's start restored: the history for the snapshot and the alarms to publish
/// again.
pub(super) struct Restore {
    pub history: VecDeque<Alarm>,
    pub republish: Vec<Alarm>,
}

/// One machine's state file, from the worker's side.
pub(super) struct Persist {
    store: Option<StateStore>,
    machine: String,
    drive: String,
    /// The history as last written (the snapshot's history follows it).
    history: VecDeque<Alarm>,
    history_len: usize,
    /// The highest alarm sequence the publisher has put (raised by the publisher task).
    confirmed: Arc<AtomicU64>,
    /// `confirmed` as last written.
    written_confirmed: u64,
    /// The highest sequence handed to the publisher.
    queued: u64,
    pub info: StateInfo,
    last_error_log: Option<Instant>,
}

impl Persist {
    /// The state of machine `machine` (drive `drive`) in `dir` (`None`: not persisted).
    /// Fails only if the directory cannot be created.
    pub fn open(
        dir: Option<&Path>,
        machine: &str,
        drive: &str,
        history_len: usize,
    ) -> std::io::Result<Self> {
        let store = dir
            .map(|d| StateStore::open(d, machine, drive))
            .transpose()?;
        let info = StateInfo {
            file: store
                .as_ref()
                .map(|s| s.path().display().to_string())
                .unwrap_or_default(),
            start: if store.is_some() {
                "new"
            } else {
                "not_persisted"
            }
            .to_string(),
            ..Default::default()
        };
        Ok(Self {
            store,
            machine: machine.to_string(),
            drive: drive.to_string(),
            history: VecDeque::new(),
            history_len,
            confirmed: Arc::new(AtomicU64::new(0)),
            written_confirmed: 0,
            queued: 0,
            info,
            last_error_log: None,
        })
    }

    /// The counter the alarm publisher raises to each sequence it has put.
    pub fn confirmed(&self) -> Arc<AtomicU64> {
        Arc::clone(&self.confirmed)
    }

    /// Reads the file, restores `pipeline` from it (levels, latches, sequence), logs and
    /// counts what happened, and writes the state back at once: a directory the daemon
    /// cannot write fails the start here rather than at the first alarm.
    pub fn restore(
        &mut self,
        pipeline: &mut MachinePipeline,
        metrics: &Metrics,
    ) -> std::io::Result<Restore> {
        let mut out = Restore {
            history: VecDeque::new(),
            republish: Vec::new(),
        };
        let Some(store) = &self.store else {
            return Ok(out);
        };
        let path = store.path();
        let now = now_ns();
        let id = self.machine.as_str();
        match store.load(u64::try_from(now / 1_000_000_000).unwrap_or(0)) {
            Loaded::Missing => {
                tracing::info!(machine = %id, file = %path.display(), "No state file yet: the machine starts clean; its state will be kept there.");
            }
            Loaded::SetAside {
                reason,
                moved_to,
                rename_error,
            } => {
                metrics.state_set_aside.with_label_values(&[id]).inc();
                self.info.start = "set_aside".to_string();
                self.info.set_aside_reason = reason.to_string();
                self.info.set_aside_to = moved_to
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default();
                tracing::error!(
                    machine = %id,
                    file = %path.display(),
                    reason = %reason,
                    moved_to = ?moved_to.as_deref().map(Path::display).map(|d| d.to_string()),
                    rename_error = ?rename_error,
                    "State file not used: set aside; the machine starts clean (alarm history, latches and sequence begin anew). Keep the file set aside for a post-mortem or delete it."
                );
            }
            Loaded::Restored(st) => {
                let st = *st;
                let restored = pipeline.restore_alarms(&st.alarms, st.alarm_sequence);
                let mut history: VecDeque<Alarm> = st
                    .history
                    .iter()
                    .filter_map(|a| Alarm::try_from(a).ok())
                    .collect();
                while history.len() > self.history_len {
                    history.pop_front();
                }
                out.republish = history
                    .iter()
                    .filter(|a| a.alarm_sequence > st.published_through)
                    .cloned()
                    .collect();
                self.confirmed
                    .store(st.published_through, Ordering::Relaxed);
                self.written_confirmed = st.published_through;
                self.queued = st.alarm_sequence;
                self.info.start = "restored".to_string();
                self.info.restored_alarms = history.len() as u64;
                self.info.restored_latched = restored.latched as u64;
                self.info.restored_sequence = st.alarm_sequence;
                self.info.republished = out.republish.len() as u64;
                metrics
                    .state_restored_alarms
                    .with_label_values(&[id])
                    .set(history.len() as f64);
                tracing::info!(
                    machine = %id,
                    file = %path.display(),
                    alarms = history.len(),
                    latched = restored.latched,
                    indicators = restored.indicators,
                    alarm_sequence = st.alarm_sequence,
                    republished = out.republish.len(),
                    written_ns = st.written_ns,
                    "State restored: alarm history, levels, latches and the alarm sequence go on from the file."
                );
                if !restored.unknown.is_empty() {
                    tracing::warn!(machine = %id, indicators = ?restored.unknown, "The state file names indicators this machine no longer has: left out.");
                }
                self.history = history;
            }
        }
        out.history = self.history.clone();
        self.write(pipeline, metrics)?;
        Ok(out)
    }

    /// Records the alarms of one pipeline call and writes the state (before they are shown
    /// or published: see the module docs).
    pub fn record(&mut self, alarms: &[Alarm], pipeline: &MachinePipeline, metrics: &Metrics) {
        if self.store.is_none() {
            return;
        }
        for a in alarms {
            self.history.push_back(a.clone());
        }
        while self.history.len() > self.history_len {
            self.history.pop_front();
        }
        self.write_logged(pipeline, metrics);
    }

    /// The publisher has confirmed alarms since the last write: write again, so that a
    /// restart does not publish them a second time.
    pub fn on_tick(&mut self, pipeline: &MachinePipeline, metrics: &Metrics) {
        if self.store.is_some() && self.confirmed.load(Ordering::Relaxed) > self.written_confirmed {
            self.write_logged(pipeline, metrics);
        }
    }

    /// An alarm with `sequence` was handed to the publisher.
    pub fn queued(&mut self, sequence: u64) {
        self.queued = self.queued.max(sequence);
    }

    /// At shutdown: waits (at most `limit`) until the publisher has put every alarm queued,
    /// then writes the state a last time.
    pub fn finish(&mut self, pipeline: &MachinePipeline, metrics: &Metrics, limit: Duration) {
        if self.store.is_none() {
            return;
        }
        let deadline = Instant::now() + limit;
        while self.confirmed.load(Ordering::Relaxed) < self.queued && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.write_logged(pipeline, metrics);
    }

    fn write_logged(&mut self, pipeline: &MachinePipeline, metrics: &Metrics) {
        if let Err(e) = self.write(pipeline, metrics) {
            let due = self
                .last_error_log
                .is_none_or(|t| t.elapsed() >= WRITE_ERROR_LOG_INTERVAL);
            if due {
                self.last_error_log = Some(Instant::now());
                tracing::error!(
                    machine = %self.machine,
                    file = %self.info.file,
                    error = %e,
                    "Cannot write the state file: alarms still go out, but a restart now would lose them (check the disk and the directory's permissions). Logged at most once a minute; counted in cyclomon_state_writes_total{{outcome=\"failed\"}}."
                );
            }
        }
    }

    fn write(&mut self, pipeline: &MachinePipeline, metrics: &Metrics) -> std::io::Result<()> {
        let Some(store) = &self.store else {
            return Ok(());
        };
        let confirmed = self.confirmed.load(Ordering::Relaxed);
        let now = now_ns();
        let st = MachineState {
            machine: self.machine.clone(),
            drive: self.drive.clone(),
            written_ns: now,
            alarm_sequence: pipeline.alarm_sequence(),
            published_through: confirmed,
            alarms: pipeline.saved_alarms(),
            history: self.history.iter().map(AlarmJson::from).collect(),
        };
        match store.write(&st) {
            Ok(()) => {
                self.written_confirmed = confirmed;
                self.info.last_write_ns = now;
                self.info.last_write_error.clear();
                metrics
                    .state_writes
                    .with_label_values(&[&self.machine, "ok"])
                    .inc();
                Ok(())
            }
            Err(e) => {
                self.info.last_write_error = e.to_string();
                metrics
                    .state_writes
                    .with_label_values(&[&self.machine, "failed"])
                    .inc();
                Err(e)
            }
        }
    }

    /// The state file, if the state is persisted.
    pub fn path(&self) -> Option<PathBuf> {
        self.store.as_ref().map(StateStore::path)
    }
}
