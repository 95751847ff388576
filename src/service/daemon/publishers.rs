//! The publisher tasks: where the workers' alarms, spectra and indicator sets reach Zenoh
//! (docs/reference.md §5). Each has its own bounded queue, so the workers never wait on
//! the network: alarms are put with `Block` and `InteractiveHigh` ([`session::put_alarm`]),
//! spectra and indicator sets with `Drop`, and indicator sets (small, one per block) do
//! not wait behind the spectra.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use tokio::sync::{broadcast, mpsc};
use tokio::task::JoinHandle;
use zenoh::Session;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

use crate::service::config::{AlarmEncoding, Settings};
use crate::service::metrics::Metrics;
use crate::service::proto::{Alarm, Level};
use crate::service::session;

/// An alarm on its way to the publisher.
#[derive(Debug, Clone)]
pub struct OutgoingAlarm {
    pub key: String,
    pub alarm: Alarm,
    /// When the worker took the event that caused it.
    pub caused_at: Instant,
    /// Raised to the alarm's sequence once it is put (the machine's state file records it).
    pub confirmed: Option<Arc<AtomicU64>>,
}

/// A spectrum or an indicator set on its way to its publisher.
#[derive(Debug, Clone)]
pub struct OutgoingPut {
    pub key: String,
    pub payload: Vec<u8>,
    pub encoding: Encoding,
}

/// The queues into the publishers, as a worker holds them (one clone per worker).
#[derive(Clone)]
pub(super) struct Outlets {
    pub alarm: mpsc::Sender<OutgoingAlarm>,
    pub spectrum: mpsc::Sender<OutgoingPut>,
    pub indicator: mpsc::Sender<OutgoingPut>,
}

/// The running publisher tasks.
pub(super) struct Publishers {
    alarm_task: Option<JoinHandle<()>>,
    spectrum_task: Option<JoinHandle<()>>,
    indicator_task: Option<JoinHandle<()>>,
    /// The daemon's own senders: the queues close once these and the workers' are gone.
    outlets: Option<Outlets>,
    /// Every alarm as it is published, for [`super::Daemon::subscribe_alarms`].
    local_alarms: broadcast::Sender<Alarm>,
}

impl Publishers {
    /// Spawns the three tasks on the current runtime; returns them and the queues into them.
    pub fn start(
        session: &Session,
        settings: &Settings,
        metrics: &Arc<Metrics>,
    ) -> (Self, Outlets) {
        let (alarm_tx, alarm_rx) = mpsc::channel(settings.queues.alarm);
        let (local_alarms, _) = broadcast::channel(1024);
        let alarm_task = tokio::spawn(alarm_publisher(
            session.clone(),
            settings.zenoh.instance.clone(),
            alarm_rx,
            settings.zenoh.alarm_encoding,
            Arc::clone(metrics),
            local_alarms.clone(),
        ));
        let (spectrum_tx, spectrum_rx) = mpsc::channel(settings.queues.spectrum);
        let spectrum_task = tokio::spawn(spectrum_publisher(session.clone(), spectrum_rx));
        let (indicator_tx, indicator_rx) = mpsc::channel(settings.queues.spectrum);
        let indicator_task = tokio::spawn(spectrum_publisher(session.clone(), indicator_rx));
        let outlets = Outlets {
            alarm: alarm_tx,
            spectrum: spectrum_tx,
            indicator: indicator_tx,
        };
        let publishers = Self {
            alarm_task: Some(alarm_task),
            spectrum_task: Some(spectrum_task),
            indicator_task: Some(indicator_task),
            outlets: Some(outlets.clone()),
            local_alarms,
        };
        (publishers, outlets)
    }

    /// Every alarm as it is published (a slow reader loses the oldest).
    pub fn subscribe_alarms(&self) -> broadcast::Receiver<Alarm> {
        self.local_alarms.subscribe()
    }

    /// Closes the queues (the workers' senders must be gone already) and waits until the
    /// alarms, then the indicator sets, then the spectra are out, each until `deadline`.
    /// Returns whether all three finished in time.
    pub async fn flush(&mut self, deadline: tokio::time::Instant) -> bool {
        let mut in_time = true;
        self.outlets = None;
        for task in [
            self.alarm_task.take(),
            self.indicator_task.take(),
            self.spectrum_task.take(),
        ]
        .into_iter()
        .flatten()
        {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            if tokio::time::timeout(left, task).await.is_err() {
                tracing::warn!("A publisher did not flush within the grace time.");
                in_time = false;
            }
        }
        in_time
    }
}

async fn alarm_publisher(
    session: Session,
    instance: String,
    mut rx: mpsc::Receiver<OutgoingAlarm>,
    form: AlarmEncoding,
    metrics: Arc<Metrics>,
    local: broadcast::Sender<Alarm>,
) {
    let zid = session.zid().to_string();
    while let Some(mut a) = rx.recv().await {
        // Who decided it: what a client checks against the liveliness token (issue 13.3).
        a.alarm.instance.clone_from(&instance);
        a.alarm.daemon_zid.clone_from(&zid);
        match session::put_alarm(&session, &a.key, &a.alarm, form).await {
            Ok(()) => {
                if let Some(c) = &a.confirmed {
                    c.fetch_max(a.alarm.alarm_sequence, Ordering::Relaxed);
                }
                metrics
                    .alarm_publish_latency
                    .observe(a.caused_at.elapsed().as_secs_f64());
                let level = Level::try_from(a.alarm.level).map_or("unspecified", |l| l.name());
                metrics
                    .alarms_published
                    .with_label_values(&[&a.alarm.machine, level])
                    .inc();
            }
            Err(e) => tracing::error!(error = %e, "Alarm put failed."),
        }
        let _ = local.send(a.alarm);
    }
}

async fn spectrum_publisher(session: Session, mut rx: mpsc::Receiver<OutgoingPut>) {
    while let Some(OutgoingPut {
        key,
        payload,
        encoding,
    }) = rx.recv().await
    {
        if let Err(e) = session
            .put(key.as_str(), payload)
            .encoding(encoding)
            .congestion_control(CongestionControl::Drop)
            .await
        {
            tracing::debug!(error = %e, key, "Spectrum put failed.");
        }
    }
}
