//! Sessions over loopback TCP (multicast scouting off, distinct free ports), every wait
//! bounded: ingest across two sessions, bad input rejected and counted, the metrics server,
//! and the `watch` and `status` clients against test sessions.

mod common;

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use common::{ChildGuard, WAIT};
use cyclomon::pipeline::SensorEvent;
use cyclomon::service::config::{AlarmEncoding, Settings};
use cyclomon::service::ingest::{Ingest, MachineQueue, RejectReason};
use cyclomon::service::keys::Topics;
use cyclomon::service::metrics::{Metrics, Readiness};
use cyclomon::service::proto::{
    AmplitudeScale, AngleBatch, Level, Quantity, SampleBatch, Status, names,
};
use cyclomon::service::{codec, http, session};
use prost::Message;
use tokio::time::timeout;
use zenoh::Wait;

/// A daemon-side peer and a client connected to it.
async fn open_pair() -> (zenoh::Session, zenoh::Session, String) {
    let (a, ep) = common::open_peer().await;
    let b = common::open_client(&ep).await;
    (a, b, ep)
}

fn accel(seq: u64, t0: i64, values: Vec<f32>) -> SampleBatch {
    SampleBatch {
        sensor_id: "acc-1".into(),
        sequence: seq,
        first_sample_ns: t0,
        sample_rate_hz: 1000.0,
        quantity: Quantity::AccelerationMS2 as i32,
        values,
    }
}

/// Waits (bounded) for the next event of the queue.
async fn next_event(q: &MachineQueue) -> SensorEvent {
    common::collect(q, 1).await.remove(0)
}

/// Puts `first` until the queue receives something (subscriptions propagate after open).
async fn put_until_received(
    b: &zenoh::Session,
    key: &str,
    msg: &SampleBatch,
    q: &MachineQueue,
) -> SensorEvent {
    common::wait_until_async(WAIT, Duration::ZERO, async || {
        session::put_protobuf(b, key, names::SAMPLE_BATCH, msg)
            .await
            .expect("put");
        tokio::time::sleep(Duration::from_millis(100)).await;
        q.events.try_recv().ok()
    })
    .await
    .expect("the first batch arrives")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_batch_put_by_one_session_arrives_decoded_in_the_other_sessions_queue() {
    let (a, b, _ep) = open_pair().await;
    let settings = Settings::defaults().expect("defaults");
    let metrics = Arc::new(Metrics::new().expect("metrics"));
    let (ingest, queues) = Ingest::new(&settings, Arc::clone(&metrics));
    let _subs = ingest.declare_subscribers(&a).await.expect("subscribe");
    let topics = Topics::new("cyclomon");

    let first = accel(1, 1_000_000_000, vec![0.25; 64]);
    let key = topics.accel("drive1", "a1");
    match put_until_received(&b, &key, &first, &queues[0]).await {
        SensorEvent::Accel { channel, batch } => {
            assert_eq!(channel, 0);
            assert_eq!(batch, first.clone().into());
        }
        other => panic!("unexpected event {other:?}"),
    }
    // Drain the repeats of the first batch (rejected as sequence_back after the first).
    tokio::time::sleep(Duration::from_millis(200)).await;
    while queues[0].events.try_recv().is_ok() {}

    // An encoder batch on its own key.
    let angles = AngleBatch {
        sensor_id: "enc-1".into(),
        sequence: 10,
        first_sample_ns: 1_000_000_000,
        sample_rate_hz: 1000.0,
        angle_rad: (0..64).map(|k| k as f64 * 0.01).collect(),
    };
    session::put_protobuf(&b, &topics.encoder("drive1"), names::ANGLE_BATCH, &angles)
        .await
        .expect("put");
    assert_eq!(
        next_event(&queues[0]).await,
        SensorEvent::Angle(angles.into())
    );
    assert!(
        metrics
            .render()
            .contains("cyclomon_samples_received_total{machine=\"drive1\",stream=\"encoder\"} 64")
    );
    drop(_subs);
    a.close().await.expect("close");
    b.close().await.expect("close");
}

/// (key, encoding, payload, stream label, machine label, expected reason)
type BadCase = (
    String,
    zenoh::bytes::Encoding,
    Vec<u8>,
    &'static str,
    &'static str,
    RejectReason,
);

fn rejected(m: &Metrics, machine: &str, stream: &str, reason: RejectReason) -> u64 {
    m.batches_rejected
        .with_label_values(&[machine, stream, reason.as_str()])
        .get()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_bad_input_is_rejected_counted_and_the_next_good_batch_passes() {
    let (a, b, _ep) = open_pair().await;
    let settings = Settings::defaults().expect("defaults");
    let metrics = Arc::new(Metrics::new().expect("metrics"));
    let (ingest, queues) = Ingest::new(&settings, Arc::clone(&metrics));
    let _subs = ingest.declare_subscribers(&a).await.expect("subscribe");
    let topics = Topics::new("cyclomon");
    let key = topics.accel("drive1", "a1");
    let period = 64_000_000; // 64 samples at 1 kHz [ns]

    let mut seq = 100u64;
    let mut t = 0i64;
    put_until_received(&b, &key, &accel(seq, t, vec![0.1; 64]), &queues[0]).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    while queues[0].events.try_recv().is_ok() {}

    let sample_enc = codec::protobuf_encoding(names::SAMPLE_BATCH);
    let mut cases: Vec<BadCase> = vec![
        (
            key.clone(),
            sample_enc.clone(),
            vec![0xff, 0xff, 0xff],
            "accel",
            "drive1",
            RejectReason::Decode,
        ),
        (
            key.clone(),
            zenoh::bytes::Encoding::APPLICATION_JSON,
            accel(seq + 1, t + period, vec![0.1; 64]).encode_to_vec(),
            "accel",
            "drive1",
            RejectReason::Encoding,
        ),
        (
            key.clone(),
            sample_enc.clone(),
            accel(seq + 1, t + period, vec![0.1, f32::NAN, 0.2]).encode_to_vec(),
            "accel",
            "drive1",
            RejectReason::NonFinite,
        ),
        (
            key.clone(),
            sample_enc.clone(),
            {
                let mut m = accel(seq + 1, t + period, vec![0.1; 64]);
                m.sample_rate_hz = 0.0;
                m.encode_to_vec()
            },
            "accel",
            "drive1",
            RejectReason::BadRate,
        ),
        (
            key.clone(),
            sample_enc.clone(),
            accel(seq + 1, t + period, vec![]).encode_to_vec(),
            "accel",
            "drive1",
            RejectReason::Empty,
        ),
        (
            key.clone(),
            sample_enc.clone(),
            accel(
                seq + 1,
                t + period,
                vec![0.0; settings.ingest.max_batch_samples + 1],
            )
            .encode_to_vec(),
            "accel",
            "drive1",
            RejectReason::Oversized,
        ),
        (
            key.clone(),
            sample_enc.clone(),
            accel(seq, t, vec![0.1; 64]).encode_to_vec(),
            "accel",
            "drive1",
            RejectReason::SequenceBack,
        ),
        (
            topics.accel("nosuch", "a1"),
            sample_enc.clone(),
            accel(0, 0, vec![0.1; 8]).encode_to_vec(),
            "accel",
            "unknown",
            RejectReason::UnknownMachine,
        ),
        (
            topics.accel("drive1", "zz"),
            sample_enc.clone(),
            accel(0, 0, vec![0.1; 8]).encode_to_vec(),
            "accel",
            "drive1",
            RejectReason::UnknownChannel,
        ),
        (
            topics.torque("drive1"),
            sample_enc.clone(),
            accel(0, 0, vec![0.1; 8]).encode_to_vec(),
            "torque",
            "drive1",
            RejectReason::UnexpectedStream,
        ),
        (
            key.clone(),
            sample_enc.clone(),
            {
                let mut m = accel(seq + 1, t + period, vec![0.1; 64]);
                m.quantity = Quantity::TorqueNm as i32;
                m.encode_to_vec()
            },
            "accel",
            "drive1",
            RejectReason::WrongQuantity,
        ),
    ];
    for (k, enc, payload, stream, machine, reason) in cases.drain(..) {
        let before = rejected(&metrics, machine, stream, reason);
        b.put(k.as_str(), payload)
            .encoding(enc)
            .await
            .expect("put bad");
        common::wait_until_async(WAIT, Duration::from_millis(10), async || {
            (rejected(&metrics, machine, stream, reason) != before).then_some(())
        })
        .await
        .unwrap_or_else(|| panic!("{reason:?} on {k} was not counted"));
        assert!(
            queues[0].events.try_recv().is_err(),
            "{reason:?} reached the queue"
        );

        // The next good batch still passes, without a gap.
        seq += 1;
        t += period;
        let good = accel(seq, t, vec![0.1; 64]);
        session::put_protobuf(&b, &key, names::SAMPLE_BATCH, &good)
            .await
            .expect("put");
        match next_event(&queues[0]).await {
            SensorEvent::Accel { batch, .. } => {
                assert_eq!(batch, good.clone().into(), "after {reason:?}")
            }
            other => panic!("after {reason:?}: unexpected {other:?}"),
        }
    }
    assert_eq!(
        metrics
            .sequence_gaps
            .with_label_values(&["drive1", "accel"])
            .get(),
        0
    );
    a.close().await.expect("close");
    b.close().await.expect("close");
}

#[test]
fn a_full_queue_drops_and_counts() {
    let mut settings = Settings::defaults().expect("defaults");
    settings.queues.ingest = 3;
    let metrics = Arc::new(Metrics::new().expect("metrics"));
    let (ingest, queues) = Ingest::new(&settings, Arc::clone(&metrics));
    let enc = codec::protobuf_encoding(names::SAMPLE_BATCH).to_string();
    for seq in 0..10u64 {
        let b = accel(seq, seq as i64 * 64_000_000, vec![0.0; 64]);
        ingest.handle("cyclomon/drive1/accel/a1", &enc, &b.encode_to_vec());
    }
    assert_eq!(queues[0].events.try_iter().count(), 3);
    assert_eq!(
        metrics
            .queue_dropped
            .with_label_values(&["drive1", "ingest"])
            .get(),
        7
    );
    assert!(
        metrics
            .render()
            .contains("cyclomon_queue_dropped_total{machine=\"drive1\",queue=\"ingest\"} 7")
    );
}

fn http_get(addr: std::net::SocketAddr, path: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(WAIT)).expect("timeout");
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"
    )
    .expect("write");
    let mut text = String::new();
    s.read_to_string(&mut text).expect("read");
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_are_served_parseable_and_readyz_follows_readiness() {
    let metrics = Arc::new(Metrics::new().expect("metrics"));
    metrics.register_machine("drive1", &["accel", "encoder"]);
    metrics
        .indicator_value
        .with_label_values(&["drive1", "mesh_1"])
        .set(0.125);
    metrics.observe_block("drive1", 0.01, 1.0);
    let readiness = Arc::new(Readiness::default());
    let server = http::MetricsServer::bind(
        "127.0.0.1:0".parse().expect("addr"),
        Arc::clone(&metrics),
        Arc::clone(&readiness),
    )
    .await
    .expect("bind");
    let addr = server.local_addr().expect("addr");

    // A second server on the same port is a clear error, not a hang.
    let clash = timeout(
        WAIT,
        http::MetricsServer::bind(addr, Arc::clone(&metrics), Arc::clone(&readiness)),
    )
    .await
    .expect("bind returns");
    match clash {
        Err(e) => assert!(e.to_string().contains(&addr.to_string()), "{e}"),
        Ok(_) => panic!("a port in use was bound twice"),
    }

    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(server.serve(async {
        let _ = stop_rx.await;
    }));
    let r = Arc::clone(&readiness);
    let (m_status, body, h, ready_before, ready_after) = tokio::task::spawn_blocking(move || {
        let (s, body) = http_get(addr, "/metrics");
        let h = http_get(addr, "/healthz").0;
        let before = http_get(addr, "/readyz");
        r.set_session_open();
        r.set_subscriptions_declared();
        r.set_calibrated();
        let after = http_get(addr, "/readyz");
        (s, body, h, before, after)
    })
    .await
    .expect("client thread");
    assert_eq!(m_status, 200);
    assert_eq!(h, 200);
    assert_eq!(ready_before.0, 503);
    assert!(ready_before.1.contains("first calibration not done"));
    assert_eq!(ready_after.0, 200);

    // Parse the exposition: every sample line is `name{labels} value` with a float value,
    // and every family has HELP and TYPE.
    let mut families = HashMap::new();
    for line in body.lines() {
        if let Some(rest) = line.strip_prefix("# HELP ") {
            families
                .entry(rest.split(' ').next().unwrap_or("").to_string())
                .or_insert(0);
        } else if line.starts_with('#') || line.is_empty() {
            continue;
        } else {
            let (series, value) = line.rsplit_once(' ').expect("`series value`");
            value
                .parse::<f64>()
                .unwrap_or_else(|_| panic!("bad value in {line}"));
            let name = series.split('{').next().unwrap_or("");
            assert!(name.starts_with("cyclomon_"), "{line}");
            if series.contains('{') {
                assert!(series.ends_with('}'), "{line}");
            }
        }
    }
    assert!(families.contains_key("cyclomon_build_info"));
    assert!(families.contains_key("cyclomon_processing_load_ratio"));
    assert!(
        body.contains("cyclomon_indicator_value{indicator=\"mesh_1\",machine=\"drive1\"} 0.125")
    );

    let _ = stop_tx.send(());
    timeout(WAIT, task)
        .await
        .expect("server stops")
        .expect("join")
        .expect("serve");
}

fn test_alarm(seq: u64) -> cyclomon::service::proto::Alarm {
    cyclomon::service::proto::Alarm {
        machine: "drive1".into(),
        indicator: "housing_pin".into(),
        order: 58.0,
        suspects: vec!["housing_pin".into()],
        level: Level::Alert as i32,
        previous_level: Level::Ok as i32,
        value: 0.5,
        alert: 0.4,
        danger: 0.8,
        speed_hz: 4.0,
        torque_nm: 20.0,
        operating_point: "s4.0_t20".into(),
        block_start_ns: 1,
        block_end_ns: 2,
        calibration_id: "cal-test".into(),
        scale: AmplitudeScale::ModelUnits as i32,
        time_ns: 3,
        reason: String::new(),
        alarm_sequence: seq,
        latched: false,
        operator: String::new(),
        cleared: Vec::new(),
        instance: String::new(),
        daemon_zid: String::new(),
        evidence: Vec::new(),
        score: 0.0,
        explanation: String::new(),
        locations: Vec::new(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_json_prints_an_alarm_put_by_a_test_session() {
    for form in [AlarmEncoding::Protobuf, AlarmEncoding::Json] {
        let (daemon, ep) = common::open_peer().await;
        // The test session stands in for the daemon: its token and its alarms name it.
        let _token = common::declare_daemon_token(&daemon, "cyclomon", "test").await;
        let mut child = ChildGuard(
            Command::new(env!("CARGO_BIN_EXE_cyclomon"))
                .args(["watch", "--json", "--count", "1", "--connect", &ep])
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
                .expect("spawn watch"),
        );
        let stdout = child.0.stdout.take().expect("stdout");
        let (line_tx, mut line_rx) = tokio::sync::mpsc::channel::<String>(4);
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if line_tx.blocking_send(line).is_err() {
                    break;
                }
            }
        });
        let key = Topics::new("cyclomon").alarm("drive1");
        let line = timeout(WAIT, async {
            let mut seq = 0;
            loop {
                seq += 1;
                let alarm = common::from_daemon(test_alarm(seq), &daemon, "test");
                session::put_alarm(&daemon, &key, &alarm, form)
                    .await
                    .expect("put");
                if let Ok(Some(l)) = timeout(Duration::from_millis(200), line_rx.recv()).await {
                    return l;
                }
            }
        })
        .await
        .expect("watch printed a line");
        let v: serde_json::Value = serde_json::from_str(&line).expect("a JSON line");
        assert_eq!(v["machine"], "drive1");
        assert_eq!(v["indicator"], "housing_pin");
        assert_eq!(v["level"], "alert");
        assert_eq!(v["previous_level"], "ok");
        assert_eq!(v["suspect"], "housing_pin");
        assert_eq!(v["calibration_id"], "cal-test");
        assert_eq!(v["instance"], "test");
        assert_eq!(v["daemon_zid"], daemon.zid().to_string());
        assert_eq!(v["trust"], "daemon");
        let out = child
            .output_within_async(WAIT)
            .await
            .expect("watch exits after --count 1");
        assert!(out.status.success());
        daemon.close().await.expect("close");
    }
}

/// `cyclomon status ARGS` run to its end (bounded), its output captured.
async fn status_output(args: &[&str]) -> std::process::Output {
    common::cyclomon_output(&[&["status"], args].concat()).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn status_answers_from_a_test_queryable_and_times_out_without_one() {
    let (daemon, ep) = common::open_peer().await;
    let topics = Topics::new("cyclomon");
    let token = common::declare_daemon_token(&daemon, "cyclomon", "test").await;
    let status = Status {
        machine: "drive1".into(),
        instance: "test".into(),
        daemon_zid: daemon.zid().to_string(),
        version: cyclomon::VERSION.into(),
        level: Level::Ok as i32,
        speed_hz: 4.0,
        torque_nm: 20.0,
        blocks_processed: 12,
        calibration_id: "cal-test".into(),
        scale: AmplitudeScale::ModelUnits as i32,
        ..Default::default()
    };
    let reply = status.clone();
    let queryable = daemon
        .declare_queryable(topics.status("drive1"))
        .callback(move |query| {
            let (bytes, enc) = codec::encode_status(&reply, AlarmEncoding::Protobuf);
            let _ = query
                .reply(query.key_expr().clone(), bytes)
                .encoding(enc)
                .wait();
        })
        .await
        .expect("queryable");

    let out = status_output(&["--json", "--timeout-s", "10", "--connect", &ep]).await;
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value =
        serde_json::from_str(text.lines().next().unwrap_or("")).expect("JSON");
    assert_eq!(v["machine"], "drive1");
    assert_eq!(v["level"], "ok");
    assert_eq!(v["blocks_processed"], 12);
    assert_eq!(v["trust"], "daemon");
    assert_eq!(v["replier_zid"], daemon.zid().to_string());
    drop(queryable);
    drop(token);

    // Another machine has no queryable, and no daemon's liveliness token is there: a clear
    // message and exit 1, within the timeout.
    let out = status_output(&["--machine", "nosuch", "--timeout-s", "1", "--connect", &ep]).await;
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no daemon is alive") && err.contains("none answered cyclomon/nosuch/status"),
        "{err}"
    );
    daemon.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_listen_port_in_use_fails_at_open() {
    let holder = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = holder.local_addr().expect("addr").port();
    let r = timeout(
        WAIT,
        session::open(session::daemon_config(&common::peer_settings(port)).expect("cfg")),
    )
    .await
    .expect("open returns");
    match r {
        Err(e) => assert!(
            e.to_string().contains("cannot open the Zenoh session"),
            "{e}"
        ),
        Ok(_) => panic!("opened on a port in use"),
    }
}
