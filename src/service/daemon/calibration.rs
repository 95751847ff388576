//! Model calibration off the workers: the start-up check that every machine's model runs,
//! and the calibration thread that runs the jobs the pipelines ask for and sends each
//! outcome back to the machine's worker through its control queue.

use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use super::worker::Control;
use super::{DaemonError, TICK};
use crate::drive::efficiency::efficiency;
use crate::drive::loads::LoadForm;
use crate::monitor::calibration::{BaselineSource, CalibrationJob};
use crate::monitor::{ModelBaseline, OperatingPoint};
use crate::pipeline::MachinePipeline;
use crate::service::config::Settings;
use crate::service::metrics::{Metrics, Readiness};
use crate::service::notify::{Heartbeat, WatchdogFeed};

/// A job for the calibration thread.
pub(super) struct CalJob {
    /// The machine's place in the configuration.
    pub machine: usize,
    pub job: CalibrationJob,
    pub source: Arc<ModelBaseline>,
}

/// Where the calibration thread sends outcomes: the workers' control queues, by machine
/// index, added as the workers start.
#[derive(Clone, Default)]
pub(super) struct Controls(Arc<Mutex<Vec<SyncSender<Control>>>>);

impl Controls {
    pub fn push(&self, control: SyncSender<Control>) {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(control);
    }

    fn get(&self, machine: usize) -> Option<SyncSender<Control>> {
        self.0
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(machine)
            .cloned()
    }
}

/// The running calibration thread.
pub(super) struct CalibrationThread {
    jobs: SyncSender<CalJob>,
    thread: JoinHandle<()>,
}

impl CalibrationThread {
    /// Starts the thread (its queue holds 16 jobs a machine); returns it and the
    /// [`Controls`] to fill with the workers' control queues.
    pub fn start(
        settings: &Settings,
        metrics: &Arc<Metrics>,
        feed: &WatchdogFeed,
    ) -> Result<(Self, Controls), DaemonError> {
        let (jobs, rx) = sync_channel::<CalJob>(settings.machines.len().max(1) * 16);
        let controls = Controls::default();
        let thread_controls = controls.clone();
        let metrics = Arc::clone(metrics);
        let machine_ids: Vec<String> = settings.machines.iter().map(|m| m.id.clone()).collect();
        let beat = feed.register("calibration");
        let thread = std::thread::Builder::new()
            .name("cyclomon-calibration".into())
            .spawn(move || run(rx, thread_controls, machine_ids, metrics, beat))
            .map_err(DaemonError::Thread)?;
        Ok((Self { jobs, thread }, controls))
    }

    /// The job queue, for a worker.
    pub fn jobs(&self) -> SyncSender<CalJob> {
        self.jobs.clone()
    }

    /// Closes the queue (the workers' senders must be gone already) and waits for the
    /// thread until `deadline`.
    pub async fn stop(self, deadline: tokio::time::Instant) {
        let Self { jobs, thread } = self;
        drop(jobs);
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        let _ =
            tokio::time::timeout(left, tokio::task::spawn_blocking(move || thread.join())).await;
    }
}

fn run(
    rx: Receiver<CalJob>,
    controls: Controls,
    machines: Vec<String>,
    metrics: Arc<Metrics>,
    beat: Heartbeat,
) {
    loop {
        beat.beat();
        let j = match rx.recv_timeout(TICK) {
            Ok(j) => j,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let t = Instant::now();
        let outcome = j.job.run(j.source.as_ref());
        let machine = machines.get(j.machine).map_or("?", String::as_str);
        match &outcome.result {
            Ok(_) => tracing::info!(
                machine,
                calibration_id = %outcome.job.id,
                speed_hz = outcome.job.model.speed_hz,
                torque_nm = outcome.job.model.torque_nm,
                swing_percent = outcome.job.model.swing_percent,
                traced = outcome.job.model.trace.is_some(),
                seconds = t.elapsed().as_secs_f64(),
                "Model calibration done."
            ),
            Err(e) => {
                metrics
                    .calibration_failures
                    .with_label_values(&[machine])
                    .inc();
                tracing::error!(machine, calibration_id = %outcome.job.id, error = %e, "Model calibration failed.");
            }
        }
        if let Some(ctl) = controls.get(j.machine) {
            // Blocking: a calibration outcome must not be lost.
            let _ = ctl.send(Control::Calibrated(outcome));
        }
    }
    beat.retire();
}

/// Start-up calibration: the model runs for every machine at a nominal point (the
/// geometric mean of its speed window, its initial torque, 25.6 kHz) before the daemon
/// calls itself ready; a model that cannot run fails the start here. Sets each machine's
/// model efficiency gauge (the measured one starts NaN), and the readiness flag once all passed.
pub(super) async fn startup_calibration(
    settings: &Settings,
    pipelines: &[MachinePipeline],
    metrics: &Metrics,
    readiness: &Readiness,
) -> Result<(), DaemonError> {
    let checks: Vec<_> = settings
        .machines
        .iter()
        .zip(pipelines)
        .map(|(m, p)| {
            let ps = p.settings().clone();
            let id = m.id.clone();
            let speed = (m.speed_min_hz * m.speed_max_hz).sqrt();
            let torque = m.torque.initial_nm();
            let drive = m.drive.clone();
            tokio::task::spawn_blocking(move || {
                let src = ps.baseline(25_600.0);
                let r = src.baseline(&OperatingPoint::new(speed, torque));
                let eta = efficiency(&drive, &drive.efficiency, LoadForm::default(), 720);
                (id, r.map(|_| ()), eta.overall)
            })
        })
        .collect();
    for c in checks {
        let (id, r, eta) = c.await.map_err(|e| DaemonError::Model {
            machine: "?".into(),
            message: e.to_string(),
        })?;
        r.map_err(|e| DaemonError::Model {
            machine: id.clone(),
            message: e.to_string(),
        })?;
        metrics.efficiency_model.with_label_values(&[&id]).set(eta);
        // Measured per block by the worker (machines.ID.efficiency); NaN until then.
        metrics.efficiency.with_label_values(&[&id]).set(f64::NAN);
    }
    readiness.set_calibrated();
    Ok(())
}
