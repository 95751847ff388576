//! The whole daemon in this process ([`Daemon::start`] on settings loaded from a temporary
//! TOML file), fed over loopback Zenoh by a second session that publishes the streaming
//! simulator (`source::publish` + `ZenohSink`, paced at 50 × real time): a housing-pin fault
//! is alarmed on `{prefix}/drive1/alarm` naming the suspect and shows in the `status` and
//! `alarm/history` queryables; a latched alarm stays after the fault is gone until an
//! `alarm/ack` query clears it (and the clearing is published); bad input on the sensor
//! topics is counted while the alarms still come; the liveliness token lives exactly as
//! long as the daemon, which stops within its grace time.
//!
//! Every wait is bounded; the sessions use distinct free loopback ports, multicast scouting
//! off. Times are machine time unless said otherwise (the publisher runs at 50 × real time).

mod common;

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Duration;

use common::{DAEMON_WAIT, WAIT};

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::FaultKind;
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{FaultSpec, SimConfig, Simulator};
use cyclomon::service::codec;
use cyclomon::service::config;
use cyclomon::service::daemon::{Daemon, DaemonOptions};
use cyclomon::service::ingest::RejectReason;
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{
    Acknowledgement, AcknowledgementResult, Alarm, AlarmHistory, Level, Quantity, SampleBatch,
    Status, names,
};
use cyclomon::service::source::{
    self, Block, PublishStats, Rate, SampleSource, SimSource, StreamConfig, ZenohSink,
};
use prost::Message;
use tokio::time::timeout;

const FS: f64 = 25_600.0;
const SPEED_HZ: f64 = 4.0;
/// Machine seconds per wall-clock second.
const RATE: f64 = 50.0;

/// A daemon on its own port and temp dir (kept alive with it).
struct Running {
    daemon: Daemon,
    endpoint: String,
    _dir: tempfile::TempDir,
}

async fn start_daemon(instance: &str, extra_toml: &str) -> Running {
    let endpoint = common::loopback(common::free_port());
    let dir = tempfile::tempdir().expect("tempdir");
    let file: PathBuf = dir.path().join("cyclomon.toml");
    let text = format!(
        "[zenoh]\nlisten = [\"{endpoint}\"]\ninstance = \"{instance}\"\n\
         [logging]\nlevel = \"warn\"\n{extra_toml}\n"
    );
    std::fs::write(&file, text).expect("write config");
    let settings = config::load_with_env(Some(&file), &HashMap::new()).expect("valid config");
    let opts = DaemonOptions {
        config_path: Some(file),
        metrics_bind: Some("127.0.0.1:0".parse().expect("addr")),
    };
    let daemon = timeout(DAEMON_WAIT, Daemon::start(settings, opts))
        .await
        .expect("the daemon starts in time")
        .expect("the daemon starts");
    Running {
        daemon,
        endpoint,
        _dir: dir,
    }
}

/// The sensor side: a peer session connected to the daemon, once the daemon's accel
/// subscription has reached it.
async fn sensor_session(endpoint: &str, topics: &Topics) -> zenoh::Session {
    let s = common::open_client(endpoint).await;
    source::wait_connected(&s, endpoint, WAIT)
        .await
        .expect("connected to the daemon");
    assert!(
        source::wait_subscribed(&s, &topics.accel("drive1", "a1"), WAIT).await,
        "the daemon's sensor subscription reaches the sensor session"
    );
    s
}

fn sim_config(fault: Option<FaultSpec>) -> SimConfig {
    SimConfig {
        fs_hz: FS,
        // The noise level is set on the healthy start, as `cyclomon demo` does.
        samples: (20.0 * FS) as u64,
        profile: MotionProfile::Constant { speed_hz: SPEED_HZ },
        torque_nm: 20.0,
        faults: fault.into_iter().collect(),
        snr_db: Some(20.0),
        seed: 7,
        ..SimConfig::table2()
    }
}

fn housing_pin(onset_s: f64) -> FaultSpec {
    FaultSpec {
        kind: FaultKind::HousingPin,
        discs: 1,
        severity: 40.0,
        onset_s,
        position: 1,
    }
}

fn simulator(fault: Option<FaultSpec>) -> Simulator {
    Simulator::new(&DriveGeometry::fca25g29(), &sim_config(fault)).expect("simulator")
}

/// A housing-pin fault from `onset_s` that is gone again at `end_s`: a faulty and a healthy
/// simulator run in step (same angle, same noise seed) and the accelerometer samples are
/// taken from the faulty one only inside [onset, end).
struct FaultWindow {
    faulty: Simulator,
    healthy: Simulator,
    end_sample: u64,
    pos: u64,
    left: u64,
}

impl SampleSource for FaultWindow {
    fn sample_rate_hz(&self) -> f64 {
        self.faulty.fs_hz()
    }
    fn accel_channels(&self) -> usize {
        1
    }
    fn remaining(&self) -> Option<u64> {
        Some(self.left)
    }
    fn next_block(&mut self, n: usize) -> Option<Block> {
        let n = n.min(usize::try_from(self.left).unwrap_or(usize::MAX));
        if n == 0 {
            return None;
        }
        let mut accel = vec![0.0; n];
        let mut angle = vec![0.0; n];
        let mut healthy = vec![0.0; n];
        let mut healthy_angle = vec![0.0; n];
        self.faulty.next_batch(n, &mut accel, &mut angle);
        self.healthy.next_batch(n, &mut healthy, &mut healthy_angle);
        for (k, a) in accel.iter_mut().enumerate() {
            if self.pos + k as u64 >= self.end_sample {
                *a = healthy[k];
            }
        }
        self.pos += n as u64;
        self.left -= n as u64;
        Some(Block {
            accel: vec![accel],
            angle_rad: Some(angle),
            torque_nm: None,
            pulses: None,
        })
    }
}

fn stream(topics: &Topics) -> StreamConfig {
    StreamConfig {
        topics: topics.clone(),
        machine: "drive1".into(),
        accel_channels: vec!["a1".into()],
        sensor_prefix: "test".into(),
        batch_s: 0.1,
        rate: Rate::Factor(RATE),
        start_ns: cyclomon::service::clock::now_ns(),
        behind_clock: true,
        torque: false,
    }
}

/// Publishes `src` on a task; the returned sender stops it early.
fn spawn_publisher(
    sensor: zenoh::Session,
    topics: &Topics,
    src: Box<dyn SampleSource>,
) -> (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<PublishStats, source::SourceError>>,
) {
    let cfg = stream(topics);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        let mut sink = ZenohSink { session: &sensor };
        let stop = async move {
            let _ = stop_rx.await;
        };
        source::publish(&mut sink, &cfg, src, stop).await
    });
    (stop_tx, task)
}

fn level(v: i32) -> Level {
    Level::try_from(v).unwrap_or(Level::Unspecified)
}

fn is_raised(v: i32) -> bool {
    matches!(level(v), Level::Alert | Level::Danger)
}

/// Waits (bounded by [`DAEMON_WAIT`]: a calibration and the analysis of the streamed data
/// come first) for the next alarm on the subscriber matching `pred`; returns it and every
/// alarm seen before it.
async fn alarm_where(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    what: &str,
    pred: impl Fn(&Alarm) -> bool,
) -> (Alarm, Vec<Alarm>) {
    let mut seen = Vec::new();
    let r = timeout(DAEMON_WAIT, async {
        loop {
            let sample = sub.recv_async().await.expect("alarm subscriber open");
            let enc = sample.encoding().to_string();
            let a = codec::decode_alarm(&enc, &sample.payload().to_bytes())
                .expect("the daemon's alarms decode");
            if pred(&a) {
                return a;
            }
            seen.push(a);
        }
    })
    .await;
    match r {
        Ok(a) => (a, seen),
        Err(_) => panic!("no alarm {what} within {DAEMON_WAIT:?}; seen: {seen:#?}"),
    }
}

/// One reply of a query (bounded), as (encoding, bytes).
async fn query(
    s: &zenoh::Session,
    key: &str,
    payload: Option<(Vec<u8>, zenoh::bytes::Encoding)>,
) -> (String, Vec<u8>) {
    let r = timeout(WAIT, async {
        let get = s.get(key).timeout(Duration::from_secs(10));
        let replies = match payload {
            Some((bytes, enc)) => get.payload(bytes).encoding(enc).await,
            None => get.await,
        }
        .expect("get");
        let reply = replies.recv_async().await.expect("a reply");
        let sample = reply.result().expect("an ok reply").clone();
        (
            sample.encoding().to_string(),
            sample.payload().to_bytes().to_vec(),
        )
    })
    .await;
    r.unwrap_or_else(|_| panic!("no reply on {key} within {WAIT:?}"))
}

async fn status_of(s: &zenoh::Session, topics: &Topics) -> Status {
    let (enc, bytes) = query(s, &topics.status("drive1"), None).await;
    codec::decode_status(&enc, &bytes).expect("status decodes")
}

async fn history_of(s: &zenoh::Session, topics: &Topics) -> AlarmHistory {
    let (enc, bytes) = query(s, &topics.alarm_history("drive1"), None).await;
    codec::decode_protobuf(&enc, names::ALARM_HISTORY, &bytes).expect("history decodes")
}

fn rejected(d: &Daemon, machine: &str, reason: RejectReason) -> u64 {
    d.metrics()
        .batches_rejected
        .with_label_values(&[machine, "accel", reason.as_str()])
        .get()
}

/// Puts bad batches on the sensor topics every 200 ms (wall) until stopped: bytes that do
/// not decode, a batch with a NaN sample (its own sensor id and sequence numbers, so it
/// cannot be mistaken for the good stream), and a good batch for a machine that is not
/// configured.
fn spawn_bad_input(
    sensor: zenoh::Session,
    topics: &Topics,
) -> (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<u64>,
) {
    let (stop_tx, mut stop_rx) = tokio::sync::oneshot::channel::<()>();
    let key = topics.accel("drive1", "a1");
    let unknown = topics.accel("drive9", "a1");
    let task = tokio::spawn(async move {
        let enc = codec::protobuf_encoding(names::SAMPLE_BATCH);
        let mut rounds = 0u64;
        loop {
            let mut nan = SampleBatch {
                sensor_id: "bad-accel".into(),
                sequence: 1_000_000 + rounds,
                first_sample_ns: cyclomon::service::clock::now_ns(),
                sample_rate_hz: FS,
                quantity: Quantity::AccelerationMS2 as i32,
                values: vec![0.5; 256],
            };
            nan.values[17] = f32::NAN;
            let mut other = nan.clone();
            other.values[17] = 0.5;
            let puts = [
                (&key, vec![0xff, 0xff, 0xff, 0x01]),
                (&key, nan.encode_to_vec()),
                (&unknown, other.encode_to_vec()),
            ];
            for (k, bytes) in puts {
                sensor
                    .put(k.as_str(), bytes)
                    .encoding(enc.clone())
                    .await
                    .expect("put bad input");
            }
            rounds += 1;
            tokio::select! {
                _ = &mut stop_rx => break,
                () = tokio::time::sleep(Duration::from_millis(200)) => {}
            }
        }
        rounds
    });
    (stop_tx, task)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fault_is_alarmed_with_its_suspect_in_status_and_history_despite_bad_input() {
    let Running {
        daemon, endpoint, ..
    } = start_daemon("zfault", "").await;
    let topics = Topics::new("cyclomon");
    let sensor = sensor_session(&endpoint, &topics).await;
    let alarms = sensor
        .declare_subscriber(topics.alarm("drive1"))
        .await
        .expect("subscribe alarms");

    let (bad_stop, bad_task) = spawn_bad_input(sensor.clone(), &topics);
    let src = SimSource::new(
        simulator(Some(housing_pin(60.0))),
        Some((200.0 * FS) as u64),
    );
    let (stop, publisher) = spawn_publisher(sensor.clone(), &topics, Box::new(src));

    let (raised, before) = alarm_where(&alarms, "raised with suspect housing_pin", |a| {
        is_raised(a.level) && a.suspects.iter().any(|s| s == "housing_pin")
    })
    .await;
    assert!(
        before.iter().all(|a| !is_raised(a.level)),
        "no condition alarm before the fault's: {before:#?}"
    );
    assert_eq!(raised.machine, "drive1");
    assert!(raised.value > raised.alert, "{raised:?}");
    assert!(raised.calibration_id.starts_with("fca25g29-"), "{raised:?}");

    // The status queryable shows the raised indicator.
    let st = status_of(&sensor, &topics).await;
    assert_eq!(st.machine, "drive1");
    assert_eq!(st.instance, "zfault");
    let ind = st
        .indicators
        .iter()
        .find(|i| i.indicator == raised.indicator)
        .unwrap_or_else(|| panic!("status lists {}: {st:#?}", raised.indicator));
    assert!(is_raised(ind.level), "{ind:?}");
    assert!(ind.suspects.iter().any(|s| s == "housing_pin"), "{ind:?}");
    assert!(is_raised(st.level), "machine level {:?}", level(st.level));
    // The fault came 60 s in, before the bin's healthy reference (4 blocks of 87
    // revolutions after the first judged one) was complete: a pin cannot be located
    // without it, the alarm carries no location and the status says why.
    assert!(raised.locations.is_empty(), "{:?}", raised.locations);
    let loc = st
        .localisation
        .as_ref()
        .expect("an encoder machine has a localisation");
    assert_eq!(loc.reference_needed, 4 * 87, "{loc:?}");
    assert!(loc.reference_revolutions < loc.reference_needed, "{loc:?}");
    let pin = loc
        .families
        .iter()
        .find(|f| f.family == "housing_pin")
        .unwrap_or_else(|| panic!("the rise tested the pin: {loc:?}"));
    assert_eq!(pin.outcome, "not_tested", "{pin:?}");
    assert!(
        pin.reason.contains("healthy reference") && pin.reason.contains("of its 348 revolutions"),
        "{pin:?}"
    );

    // Bad input has been flowing all along: counted, no harm done.
    let _ = bad_stop.send(());
    let bad_rounds = timeout(WAIT, bad_task)
        .await
        .expect("bad input stops")
        .expect("join");
    assert!(bad_rounds >= 2, "bad input was put ({bad_rounds} rounds)");
    for (machine, reason) in [
        ("drive1", RejectReason::Decode),
        ("drive1", RejectReason::NonFinite),
        ("unknown", RejectReason::UnknownMachine),
    ] {
        let n = rejected(&daemon, machine, reason);
        assert!(
            n >= 1,
            "{machine}/{}: {n} rejected; metrics:\n{}",
            reason.as_str(),
            daemon.metrics().render()
        );
    }
    let render = daemon.metrics().render();
    assert!(
        render.contains(
            "cyclomon_batches_rejected_total{machine=\"unknown\",reason=\"unknown_machine\",stream=\"accel\"}"
        ),
        "{render}"
    );

    // A client that joins late catches up from the history.
    let late = common::open_client(&endpoint).await;
    source::wait_connected(&late, &endpoint, WAIT)
        .await
        .expect("late client connected");
    let h = history_of(&late, &topics).await;
    assert_eq!(h.machine, "drive1");
    assert!(
        h.alarms
            .iter()
            .any(|a| a.alarm_sequence == raised.alarm_sequence && a == &raised),
        "history holds the raised alarm {raised:?}: {h:#?}"
    );

    let _ = stop.send(());
    let stats = timeout(WAIT, publisher)
        .await
        .expect("publisher stops")
        .expect("join")
        .expect("publishing works");
    assert!(stats.messages > 0);
    assert_eq!(
        daemon
            .metrics()
            .queue_dropped
            .with_label_values(&["drive1", "ingest"])
            .get(),
        0,
        "nothing dropped at rate {RATE}"
    );
    common::close(&late).await;
    common::close(&sensor).await;
    assert!(daemon.shutdown(Duration::from_secs(10)).await);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_latched_alarm_stays_after_the_fault_until_acknowledged() {
    let Running {
        daemon, endpoint, ..
    } = start_daemon("zlatch", "[alarms]\nlatching = true\n").await;
    let topics = Topics::new("cyclomon");
    let sensor = sensor_session(&endpoint, &topics).await;
    let alarms = sensor
        .declare_subscriber(topics.alarm("drive1"))
        .await
        .expect("subscribe alarms");

    // Fault from 60 s to 110 s, then healthy.
    let src = FaultWindow {
        faulty: simulator(Some(housing_pin(60.0))),
        healthy: simulator(None),
        end_sample: (110.0 * FS) as u64,
        pos: 0,
        left: (600.0 * FS) as u64,
    };
    let (stop, publisher) = spawn_publisher(sensor.clone(), &topics, Box::new(src));

    let (raised, _) = alarm_where(&alarms, "raised with suspect housing_pin", |a| {
        is_raised(a.level) && a.suspects.iter().any(|s| s == "housing_pin")
    })
    .await;
    assert!(raised.latched, "a raised alarm is latched: {raised:?}");
    let name = raised.indicator.clone();

    // The fault is gone: the value falls under the alert limit's clearing level and stays
    // there for more than the off delay (3 blocks), so the live level is `ok`; the
    // announced one stays (latched).
    let mut below_since: Option<u64> = None;
    let st = common::wait_until_async(DAEMON_WAIT, Duration::from_millis(50), async || {
        let st = status_of(&sensor, &topics).await;
        let below = st
            .indicators
            .iter()
            .any(|i| i.indicator == name && i.latched && i.value < 0.9 * i.alert);
        match (below, below_since) {
            (false, _) => below_since = None,
            (true, None) => below_since = Some(st.blocks_processed),
            (true, Some(b)) if st.blocks_processed >= b + 4 => return Some(st),
            (true, Some(_)) => {}
        }
        None
    })
    .await
    .expect("the indicator's value falls after the fault, the level stays latched");
    let ind = st
        .indicators
        .iter()
        .find(|i| i.indicator == name)
        .expect("indicator");
    assert!(is_raised(ind.level), "still announced raised: {ind:?}");
    assert!(
        ind.value < ind.alert,
        "the value is back under alert: {ind:?}"
    );

    // No clearing was published by itself: drain what came, none lowers our indicator.
    while let Ok(Some(s)) = alarms.try_recv() {
        let a = codec::decode_alarm(&s.encoding().to_string(), &s.payload().to_bytes())
            .expect("decode");
        if a.indicator == name {
            assert!(
                is_raised(a.level),
                "a latched indicator does not fall by itself: {a:?}"
            );
        }
    }

    // Refused, each with a reason in the reply and a count: an unknown indicator, no
    // operator, an empty payload, a wildcard key (which reaches the machine's queryable).
    let enc = codec::protobuf_encoding(names::ACKNOWLEDGEMENT);
    let ack_of = |indicator: &str, operator: &str| Acknowledgement {
        machine: "drive1".into(),
        indicator: indicator.into(),
        operator: operator.into(),
        ..Default::default()
    };
    let refusals: [(&str, &str, Option<Acknowledgement>, &str); 4] = [
        (
            "unknown_indicator",
            "cyclomon/drive1/alarm/ack",
            Some(ack_of("no_such_indicator", "test")),
            "no_such_indicator",
        ),
        (
            "no_operator",
            "cyclomon/drive1/alarm/ack",
            Some(ack_of("", "")),
            "operator",
        ),
        ("empty", "cyclomon/drive1/alarm/ack", None, "empty"),
        (
            "not_one_machine",
            "cyclomon/drive$*/alarm/ack",
            Some(ack_of("", "mallory")),
            "exactly one machine",
        ),
    ];
    for (outcome, key, ack, says) in refusals {
        let payload = Some((
            ack.map(|a| a.encode_to_vec()).unwrap_or_default(),
            enc.clone(),
        ));
        let (renc, rbytes) = query(&sensor, key, payload).await;
        let r: AcknowledgementResult =
            codec::decode_protobuf(&renc, names::ACKNOWLEDGEMENT_RESULT, &rbytes).expect("decode");
        assert!(r.cleared.is_empty(), "{outcome}: {r:?}");
        assert!(
            r.error.contains(says),
            "{outcome}: the reply says why: {r:?}"
        );
        let counted = daemon
            .metrics()
            .acknowledgements
            .with_label_values(&["drive1", outcome])
            .get();
        assert_eq!(counted, 1, "{outcome} is counted once");
    }
    // The case: one empty put, no operator, on a wildcard: refused and counted.
    sensor
        .put("cyclomon/*/alarm/ack", Vec::<u8>::new())
        .await
        .expect("put");
    let refused_put = common::wait_until_async(WAIT, Duration::from_millis(50), async || {
        let n = daemon
            .metrics()
            .acknowledgements
            .with_label_values(&["drive1", "not_one_machine"])
            .get();
        (n == 2).then_some(())
    })
    .await;
    assert!(
        refused_put.is_some(),
        "the wildcard put is refused and counted"
    );
    let st = status_of(&sensor, &topics).await;
    let ind = st
        .indicators
        .iter()
        .find(|i| i.indicator == name)
        .expect("indicator");
    assert!(
        ind.latched,
        "no refused acknowledgement cleared the latch: {ind:?}"
    );
    assert_eq!(
        daemon
            .metrics()
            .acknowledgements
            .with_label_values(&["drive1", "accepted"])
            .get(),
        0
    );

    // `cyclomon ack` as operator alice: the reply says what was cleared...
    let out = common::cyclomon_output(&[
        "ack",
        "--machine",
        "drive1",
        "--operator",
        "alice",
        "--connect",
        &endpoint,
    ])
    .await;
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "cyclomon ack: {stdout} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("acknowledged by alice") && stdout.contains(&name),
        "cyclomon ack says what it cleared: {stdout}"
    );
    assert_eq!(
        daemon
            .metrics()
            .acknowledgements
            .with_label_values(&["drive1", "accepted"])
            .get(),
        1,
        "the accepted acknowledgement is counted"
    );

    // ...the clearing transition is published, marked with the operator...
    let (cleared, _) = alarm_where(&alarms, "clearing the latched indicator", |a| {
        a.indicator == name && level(a.level) == Level::Ok
    })
    .await;
    assert!(is_raised(cleared.previous_level), "{cleared:?}");
    assert!(!cleared.latched, "{cleared:?}");
    assert_eq!(cleared.operator, "alice", "{cleared:?}");
    assert_eq!(cleared.reason, "acknowledged", "{cleared:?}");
    // ...then the acknowledgement event: who, when, what was cleared, the next sequence.
    let (event, falls) = alarm_where(&alarms, "the acknowledgement event", |a| {
        a.indicator == "machine" && a.reason == "acknowledged"
    })
    .await;
    assert_eq!(event.operator, "alice", "{event:?}");
    assert!(event.cleared.contains(&name), "{event:?}");
    for f in &falls {
        assert_eq!(f.operator, "alice", "every fall names the operator: {f:?}");
        assert!(event.cleared.contains(&f.indicator), "{f:?} in {event:?}");
    }
    let last_fall = falls.last().unwrap_or(&cleared).alarm_sequence;
    assert_eq!(event.alarm_sequence, last_fall + 1, "{event:?}");
    assert!(event.time_ns > 0, "{event:?}");
    // ...and kept in the history, which `cyclomon history --json` prints.
    let h = history_of(&sensor, &topics).await;
    assert!(
        h.alarms
            .iter()
            .any(|a| a.alarm_sequence == event.alarm_sequence && a.operator == "alice"),
        "the event is in the history"
    );
    let out = common::cyclomon_output(&[
        "history",
        "--machine",
        "drive1",
        "--json",
        "--connect",
        &endpoint,
    ])
    .await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect();
    let last = lines.last().expect("history lines");
    assert_eq!(last["reason"], "acknowledged", "{last}");
    assert_eq!(last["operator"], "alice", "{last}");
    assert_eq!(last["alarm_sequence"], event.alarm_sequence, "{last}");
    assert!(
        lines
            .iter()
            .any(|l| l["indicator"] == name.as_str() && l["latched"] == true),
        "the raised, latched alarm is in the history too"
    );
    let st = status_of(&sensor, &topics).await;
    let ind = st
        .indicators
        .iter()
        .find(|i| i.indicator == name)
        .expect("indicator");
    assert_eq!(level(ind.level), Level::Ok, "{ind:?}");
    assert!(!ind.latched, "{ind:?}");

    let _ = stop.send(());
    let _ = timeout(WAIT, publisher).await.expect("publisher stops");
    common::close(&sensor).await;
    assert!(daemon.shutdown(Duration::from_secs(10)).await);
}

/// Liveliness tokens under `key` that answer a liveliness query (bounded).
async fn alive(s: &zenoh::Session, key: &str) -> usize {
    let replies = s
        .liveliness()
        .get(key)
        .timeout(Duration::from_secs(2))
        .await
        .expect("liveliness get");
    let mut n = 0;
    while let Ok(Ok(r)) = timeout(Duration::from_secs(5), replies.recv_async()).await {
        if r.result().is_ok() {
            n += 1;
        }
    }
    n
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_liveliness_token_lives_as_long_as_the_daemon_which_stops_in_its_grace_time() {
    let Running {
        daemon, endpoint, ..
    } = start_daemon("zlive", "").await;
    let topics = Topics::new("cyclomon");
    let client = common::open_client(&endpoint).await;
    source::wait_connected(&client, &endpoint, WAIT)
        .await
        .expect("connected");
    // The token names the daemon's session (issue 13.3): `{prefix}/@daemon/{instance}/{zid}`.
    let key = topics.liveliness("zlive", &daemon.session().zid().to_string());
    assert_eq!(
        key,
        format!("cyclomon/@daemon/zlive/{}", daemon.session().zid())
    );
    let found = common::wait_until_async(WAIT, Duration::from_millis(100), async || {
        (alive(&client, &key).await == 1).then_some(())
    })
    .await;
    assert!(found.is_some(), "the daemon's token {key} is visible");
    assert_eq!(alive(&client, "cyclomon/@daemon/other/**").await, 0);
    assert_eq!(alive(&client, &topics.liveliness_all()).await, 1);

    let grace = Duration::from_secs(5);
    let t = std::time::Instant::now();
    let stopped = timeout(grace * 2, daemon.shutdown(grace))
        .await
        .expect("shutdown returns");
    assert!(stopped, "shutdown reports it stopped in time");
    assert!(
        t.elapsed() <= grace + Duration::from_millis(500),
        "{:?}",
        t.elapsed()
    );
    let gone = common::wait_until_async(WAIT, Duration::from_millis(100), async || {
        (alive(&client, &key).await == 0).then_some(())
    })
    .await;
    assert!(gone.is_some(), "the token {key} is gone after shutdown");
    common::close(&client).await;
}

const TWO_MACHINES: &str = "[machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\n\
     torque_nm = 20.0\n[machines.drive2]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\n\
     torque_nm = 20.0\n";

/// The forged pair of issue 12: an accelerometer batch at 1e-13 Hz, then an encoder batch
/// (the pipeline's `drain` indexed out of bounds on it).
async fn put_poison(sensor: &zenoh::Session, topics: &Topics, round: u64) {
    let now = cyclomon::service::clock::now_ns();
    let accel = SampleBatch {
        sensor_id: "forged-accel".into(),
        sequence: round,
        first_sample_ns: now,
        sample_rate_hz: 1e-13,
        quantity: Quantity::AccelerationMS2 as i32,
        values: vec![0.5; 2560],
    };
    let angle = cyclomon::service::proto::AngleBatch {
        sensor_id: "forged-encoder".into(),
        sequence: round,
        first_sample_ns: now,
        sample_rate_hz: FS,
        angle_rad: (0..2560).map(|i| f64::from(i) * 1e-3).collect(),
    };
    for (key, bytes, schema) in [
        (
            topics.accel("drive1", "a1"),
            accel.encode_to_vec(),
            names::SAMPLE_BATCH,
        ),
        (
            topics.encoder("drive1"),
            angle.encode_to_vec(),
            names::ANGLE_BATCH,
        ),
    ] {
        sensor
            .put(key, bytes)
            .encoding(codec::protobuf_encoding(schema))
            .await
            .expect("put forged batch");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Issue 12, item 1: a forged batch pair that made drive1's pipeline panic neither takes
/// the machine down silently nor stops drive2: drive1 either rejects the batches or goes
/// `not_ok` with reason `internal_error` (counted in `cyclomon_worker_failures_total`, its
/// pipeline rebuilt), while drive2 keeps producing blocks.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panicking_machine_is_contained_and_the_other_goes_on() {
    let Running {
        daemon, endpoint, ..
    } = start_daemon("zpanic", TWO_MACHINES).await;
    let topics = Topics::new(daemon.settings().zenoh.prefix.clone());
    let sensor = sensor_session(&endpoint, &topics).await;
    let m = daemon.metrics();
    let failures = || m.worker_failures.with_label_values(&["drive1"]).get();
    let blocks2 = || m.blocks_processed.with_label_values(&["drive2"]).get();
    assert_eq!(failures(), 0);
    assert!(
        m.render()
            .contains("cyclomon_worker_failures_total{machine=\"drive1\"} 0"),
        "the failure counter is exported at 0 from the start"
    );

    let mut cfg = stream(&topics);
    cfg.machine = "drive2".into();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let s2 = sensor.clone();
    let publisher = tokio::spawn(async move {
        let mut sink = ZenohSink { session: &s2 };
        let stop = async move {
            let _ = stop_rx.await;
        };
        source::publish(
            &mut sink,
            &cfg,
            Box::new(SimSource::new(simulator(None), Some((120.0 * FS) as u64))),
            stop,
        )
        .await
    });

    put_poison(&sensor, &topics, 1).await;
    let drive1_rejected = || {
        RejectReason::ALL
            .iter()
            .map(|r| {
                ["accel", "encoder"]
                    .iter()
                    .map(|s| {
                        m.batches_rejected
                            .with_label_values(&["drive1", s, r.as_str()])
                            .get()
                    })
                    .sum::<u64>()
            })
            .sum::<u64>()
    };
    let contained = timeout(WAIT, async {
        loop {
            if drive1_rejected() > 0 {
                return false;
            }
            if failures() >= 1 {
                let st = status_of(&sensor, &topics).await;
                if level(st.level) == Level::NotOk && st.reason == "internal_error" {
                    return true;
                }
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
    .unwrap_or_else(|_| {
        panic!(
            "drive1 neither rejected the forged batches nor went not_ok/internal_error; metrics:\n{}",
            m.render()
        )
    });
    if contained {
        // Restarted from its settings, not given up: still ready (the give-up after
        // repeated failures is the worker's unit test; no network input reaches it twice).
        assert!(
            daemon.readiness().is_ready(),
            "{:?}",
            daemon.readiness().missing()
        );
    }

    // drive2 goes on: blocks keep coming after drive1's trouble.
    let before = blocks2();
    let more = common::wait_until_async(DAEMON_WAIT, Duration::from_millis(100), async || {
        (blocks2() >= before + 2).then_some(())
    })
    .await;
    assert!(
        more.is_some(),
        "drive2 keeps producing blocks ({before} then {})",
        blocks2()
    );

    let _ = stop_tx.send(());
    let _ = timeout(WAIT, publisher).await;
    common::close(&sensor).await;
    assert!(daemon.shutdown(Duration::from_secs(10)).await);
}

/// Issue 12: `cyclomon status` with two machines printed only the first: every reply to
/// the wildcard query carried the query's key, and the getter's consolidation kept one.
/// Each machine now replies on its own key.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wildcard_status_query_is_answered_by_every_machine() {
    let Running {
        daemon, endpoint, ..
    } = start_daemon("zstatus", TWO_MACHINES).await;
    let topics = Topics::new(daemon.settings().zenoh.prefix.clone());
    let client = common::open_client(&endpoint).await;
    source::wait_connected(&client, &endpoint, WAIT)
        .await
        .expect("connected to the daemon");
    let key = topics.status("*");
    let machines = timeout(WAIT, async {
        let replies = client
            .get(key.as_str())
            .timeout(Duration::from_secs(5))
            .await
            .expect("get");
        let mut machines = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            let sample = reply.result().expect("an ok reply");
            let st =
                codec::decode_status(&sample.encoding().to_string(), &sample.payload().to_bytes())
                    .expect("status decodes");
            assert_eq!(sample.key_expr().as_str(), topics.status(&st.machine));
            machines.push(st.machine);
        }
        machines.sort();
        machines
    })
    .await
    .expect("the replies end within the query timeout");
    assert_eq!(machines, ["drive1", "drive2"]);
    common::close(&client).await;
    assert!(daemon.shutdown(Duration::from_secs(10)).await);
}
