//! The publisher tasks: where the workers' alarms, spectra and indicator sets reach Zenoh
//! (docs/reference.md §5). Each has its own bounded queue, so the workers never wait on
//! the network: alarms are put with `Block` and `InteractiveHigh`, spectra and indicator
//! sets with `Drop`, and indicator sets (small, one per block) do not wait behind the
//! spectra.
//!
//! **Alarms survive router outages** (issue 13.5). Each machine's alarm key has a zenoh-ext
//! advanced publisher ([`AlarmPublisher`]): every alarm and acknowledgement event it puts is
//! kept in a cache of the last `publish.alarm_cache`, numbered by the publisher (the Zenoh
//! source info: this session's id, the publisher's entity id and its sequence number), the
//! publisher holds a liveliness token and a heartbeat announces its last number every
//! `publish.alarm_heartbeat_s`. A put while the router is down returns `Ok` and reaches
//! nobody, but stays in the cache: an advanced subscriber (`cyclomon watch`, the Python
//! client) that sees the token come back, or a heartbeat number it has not received, or a
//! gap in the numbers, asks the cache for what it missed; one that starts late asks for the
//! whole cache. All of it is zenoh-ext's: the cache's queryable, the token and the heartbeat
//! live under `{alarm key}/@adv/pub/{zid}/{eid}/_` (docs/reference.md §5).

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::{broadcast, mpsc};
use tokio::task::JoinHandle;
use zenoh::Session;
use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};
use zenoh_ext::{AdvancedPublisher, AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

use super::{DaemonError, transport};
use crate::service::codec::encode_alarm;
use crate::service::config::{AlarmEncoding, PublishSettings, Settings};
use crate::service::keys::Topics;
use crate::service::metrics::Metrics;
use crate::service::proto::{Alarm, Level};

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

/// One machine's alarm key as an advanced publisher: cache, sequence numbers, heartbeat,
/// liveliness token (see the module docs).
pub(super) struct AlarmPublisher {
    publisher: AdvancedPublisher<'static>,
}

impl AlarmPublisher {
    /// Declares the advanced publisher of `key` on `session`: reliable (`Block`,
    /// `InteractiveHigh`), with the cache and heartbeat of `p`.
    pub fn declare(
        session: &Session,
        key: String,
        p: &PublishSettings,
    ) -> Result<Self, DaemonError> {
        let heartbeat = Duration::from_secs_f64(p.alarm_heartbeat_s);
        let publisher = zenoh::Wait::wait(
            session
                .declare_publisher(key.clone())
                .congestion_control(CongestionControl::Block)
                .priority(Priority::InteractiveHigh)
                .cache(CacheConfig::default().max_samples(p.alarm_cache))
                .sample_miss_detection(MissDetectionConfig::default().heartbeat(heartbeat))
                .publisher_detection(),
        )
        .map_err(|e| transport("declare_publisher (advanced, with cache)", &key, e))?;
        Ok(Self { publisher })
    }

    /// Puts an alarm in encoding `form`: into the cache, and to every subscriber the
    /// network reaches now. `Ok` also when nobody is reached (a router outage): the cache
    /// holds it for the subscribers that ask later.
    pub fn put(&self, alarm: &Alarm, form: AlarmEncoding) -> Result<(), String> {
        let (bytes, encoding) = encode_alarm(alarm, form);
        zenoh::Wait::wait(self.publisher.put(bytes).encoding(encoding)).map_err(|e| e.to_string())
    }
}

impl Publishers {
    /// Declares every machine's alarm publisher ([`AlarmPublisher`]) and spawns the three
    /// tasks on the current runtime; returns them and the queues into them.
    pub fn start(
        session: &Session,
        settings: &Settings,
        metrics: &Arc<Metrics>,
    ) -> Result<(Self, Outlets), DaemonError> {
        let topics = Topics::new(settings.zenoh.prefix.clone());
        let mut alarm_publishers = HashMap::new();
        for m in &settings.machines {
            let key = topics.alarm(&m.id);
            let p = AlarmPublisher::declare(session, key.clone(), &settings.publish)?;
            alarm_publishers.insert(key, p);
        }
        tracing::info!(
            cache = settings.publish.alarm_cache,
            heartbeat_s = settings.publish.alarm_heartbeat_s,
            machines = alarm_publishers.len(),
            "Alarm publishers declared: each keeps its last alarms for subscribers that join late or miss some (router outages)."
        );
        let (alarm_tx, alarm_rx) = mpsc::channel(settings.queues.alarm);
        let (local_alarms, _) = broadcast::channel(1024);
        let alarm_task = tokio::spawn(alarm_publisher(
            session.zid().to_string(),
            alarm_publishers,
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
        Ok((publishers, outlets))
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

/// The alarm task: each alarm from the queue to its machine's [`AlarmPublisher`]. The
/// publishers go with the task (at shutdown, once the queue is flushed).
async fn alarm_publisher(
    zid: String,
    publishers: HashMap<String, AlarmPublisher>,
    instance: String,
    mut rx: mpsc::Receiver<OutgoingAlarm>,
    form: AlarmEncoding,
    metrics: Arc<Metrics>,
    local: broadcast::Sender<Alarm>,
) {
    while let Some(mut a) = rx.recv().await {
        // Who decided it: what a client checks against the liveliness token (issue 13.3).
        // The publisher's source info carries this session's id.
        a.alarm.instance.clone_from(&instance);
        a.alarm.daemon_zid.clone_from(&zid);
        let put = match publishers.get(&a.key) {
            Some(p) => p.put(&a.alarm, form),
            None => Err(format!("no alarm publisher for {}", a.key)),
        };
        match put {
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
            Err(e) => tracing::error!(error = %e, key = %a.key, "Alarm put failed."),
        }
        let _ = local.send(a.alarm);
    }
    drop(publishers);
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
