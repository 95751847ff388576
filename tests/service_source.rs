//! Sensor sources over loopback Zenoh (multicast off, free ports, every wait bounded):
//! the simulator and a recording published at `--rate max` into a peer running the real
//! ingest — every batch arrives, none rejected, no gap, values bit for bit; and the
//! `simulate --publish` / `replay` commands as processes.

use std::process::Command;
use std::sync::Arc;
use std::time::Duration;

use cyclomon::drive::DriveGeometry;
use cyclomon::io::read::read_recording;
use cyclomon::model::SimConfig;
use cyclomon::model::simulator::Simulator;
use cyclomon::pipeline::SensorEvent;
use cyclomon::service::config::{Settings, TorqueSource};
use cyclomon::service::ingest::{Ingest, MachineQueue};
use cyclomon::service::keys::Topics;
use cyclomon::service::metrics::Metrics;
use cyclomon::service::session;
use cyclomon::service::source::{self, Rate, SimSource, StreamConfig, ZenohSink};
use tokio::time::timeout;

const WAIT: Duration = Duration::from_secs(30);

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind 0");
    l.local_addr().expect("addr").port()
}

/// A daemon-side peer listening on a free port with the real ingest.
struct TestPeer {
    session: zenoh::Session,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    queue: MachineQueue,
    metrics: Arc<Metrics>,
    endpoint: String,
}

async fn test_peer(torque: bool) -> TestPeer {
    let port = free_port();
    let mut s = Settings::defaults().expect("defaults");
    s.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
    s.queues.ingest = 100_000;
    if torque {
        s.machines[0].torque = TorqueSource::Stream { initial_nm: 0.0 };
    }
    let metrics = Arc::new(Metrics::new().expect("metrics"));
    let (ingest, mut queues) = Ingest::new(&s, Arc::clone(&metrics));
    let session = session::open(session::daemon_config(&s.zenoh).expect("cfg"))
        .await
        .expect("open");
    let subs = ingest.declare_subscribers(&session).await.expect("subs");
    TestPeer {
        session,
        _subs: subs,
        queue: queues.remove(0),
        metrics,
        endpoint: format!("tcp/127.0.0.1:{port}"),
    }
}

fn rejected_total(m: &Metrics) -> f64 {
    m.render()
        .lines()
        .filter(|l| l.starts_with("cyclomon_batches_rejected_total"))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

/// Collects `n` events (bounded wait).
async fn collect(q: &MachineQueue, n: usize) -> Vec<SensorEvent> {
    let mut got = Vec::new();
    timeout(WAIT, async {
        while got.len() < n {
            match q.events.try_recv() {
                Ok(e) => got.push(e),
                Err(_) => tokio::time::sleep(Duration::from_millis(5)).await,
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("{n} events within the timeout, got {}", got.len()));
    got
}

/// Splits events into accel values, angles and torques, asserting order and no gap.
fn split(events: &[SensorEvent]) -> (Vec<f32>, Vec<f64>, Vec<f32>) {
    let (mut a, mut th, mut tq) = (Vec::new(), Vec::new(), Vec::new());
    let (mut sa, mut se, mut st) = (0u64, 0u64, 0u64);
    let mut last_ns = None;
    for e in events {
        match e {
            SensorEvent::Accel { channel: 0, batch } => {
                assert_eq!(batch.header.sequence, sa, "accel sequence");
                sa += 1;
                if let Some(t) = last_ns {
                    assert!(batch.header.first_sample_ns > t);
                }
                last_ns = Some(batch.header.first_sample_ns);
                a.extend_from_slice(&batch.values);
            }
            SensorEvent::Angle(b) => {
                assert_eq!(b.header.sequence, se, "encoder sequence");
                se += 1;
                th.extend_from_slice(&b.angle_rad);
            }
            SensorEvent::Torque(b) => {
                assert_eq!(b.header.sequence, st, "torque sequence");
                st += 1;
                tq.extend_from_slice(&b.values);
            }
            other => panic!("unexpected event {other:?}"),
        }
    }
    (a, th, tq)
}

fn table2() -> SimConfig {
    let mut cfg = SimConfig::table2();
    cfg.snr_db = Some(10.0);
    cfg.samples = 40_000;
    cfg
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulated_stream_arrives_complete_and_bit_exact() {
    let peer = test_peer(true).await;
    let drive = DriveGeometry::fca25g29();
    let cfg = table2();
    let client = session::open(session::client_config(Some(&peer.endpoint), None).expect("cfg"))
        .await
        .expect("open client");
    source::wait_connected(&client, &peer.endpoint, Duration::from_secs(10))
        .await
        .expect("connected");
    let topics = Topics::new("cyclomon");
    assert!(
        source::wait_subscribed(
            &client,
            &topics.accel("drive1", "a1"),
            Duration::from_secs(10)
        )
        .await
    );
    let stream = StreamConfig {
        topics,
        machine: "drive1".into(),
        accel_channels: vec!["a1".into()],
        sensor_prefix: "test".into(),
        batch_s: 0.1,
        rate: Rate::Max,
        start_ns: 1_700_000_000_000_000_000,
        torque: true,
    };
    let sim = Simulator::new(&drive, &cfg).expect("sim");
    let mut sink = ZenohSink { session: &client };
    let stats = timeout(
        WAIT,
        source::publish(
            &mut sink,
            &stream,
            Box::new(SimSource::new(sim, Some(40_000))),
            std::future::pending(),
        ),
    )
    .await
    .expect("in time")
    .expect("publishes");
    assert_eq!(stats.rounds, 20);
    assert_eq!(stats.samples, 40_000);
    let events = collect(&peer.queue, 60).await;
    let (a, th, tq) = split(&events);
    let mut reference = Simulator::new(&drive, &cfg).expect("sim");
    let (mut ra, mut rth) = (vec![0.0; 40_000], vec![0.0; 40_000]);
    reference.next_batch(40_000, &mut ra, &mut rth);
    let ra32: Vec<f32> = ra.iter().map(|&v| v as f32).collect();
    assert_eq!(a.len(), 40_000);
    assert!(a.iter().zip(&ra32).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(th.iter().zip(&rth).all(|(x, y)| x.to_bits() == y.to_bits()));
    assert_eq!(th.len(), 40_000);
    assert!(tq.iter().all(|&t| t == cfg.torque_nm as f32));
    assert_eq!(rejected_total(&peer.metrics), 0.0);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(peer.queue.events.try_recv().is_err(), "nothing more");
    let _ = timeout(Duration::from_secs(2), client.close()).await;
    let _ = timeout(Duration::from_secs(2), peer.session.close()).await;
}

fn cyclomon(args: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_cyclomon"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn cyclomon")
}

async fn wait_exit(child: std::process::Child) -> std::process::Output {
    timeout(
        WAIT,
        tokio::task::spawn_blocking(move || child.wait_with_output()),
    )
    .await
    .expect("the process ends in time")
    .expect("join")
    .expect("output")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_publish_as_a_process() {
    let peer = test_peer(false).await;
    let child = cyclomon(&[
        "simulate",
        "--publish",
        "--machine",
        "drive1",
        "--rate",
        "max",
        "--seconds",
        "1",
        "--snr-db",
        "20",
        "--seed",
        "7",
        "--connect",
        &peer.endpoint,
    ]);
    let out = wait_exit(child).await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let events = collect(&peer.queue, 20).await;
    let (a, th, tq) = split(&events);
    assert_eq!((a.len(), th.len(), tq.len()), (20_000, 20_000, 0));
    let mut cfg = SimConfig::table2();
    cfg.snr_db = Some(20.0);
    cfg.seed = 7;
    cfg.samples = 20_000;
    let mut reference = Simulator::new(&DriveGeometry::fca25g29(), &cfg).expect("sim");
    let (mut ra, mut rth) = (vec![0.0; 20_000], vec![0.0; 20_000]);
    reference.next_batch(20_000, &mut ra, &mut rth);
    assert!(
        a.iter()
            .zip(&ra)
            .all(|(x, y)| x.to_bits() == (*y as f32).to_bits())
    );
    assert_eq!(rejected_total(&peer.metrics), 0.0);
    let _ = timeout(Duration::from_secs(2), peer.session.close()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_as_a_process_and_its_errors() {
    let dir = tempfile::tempdir().expect("tmp");
    let csv = dir.path().join("rec.csv");
    let out = Command::new(env!("CARGO_BIN_EXE_cyclomon"))
        .args([
            "simulate",
            "--seconds",
            "0.55",
            "--snr-db",
            "15",
            "--quiet",
            "--out",
        ])
        .arg(&csv)
        .output()
        .expect("simulate");
    assert!(out.status.success());
    let peer = test_peer(true).await;
    let child = cyclomon(&[
        "replay",
        "--input",
        csv.to_str().expect("utf-8"),
        "--machine",
        "drive1",
        "--rate",
        "0",
        "--torque-stream",
        "--connect",
        &peer.endpoint,
    ]);
    let out = wait_exit(child).await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // 0.55 s at 20 kHz: five full batches and a half one, three streams.
    let events = collect(&peer.queue, 18).await;
    let (a, th, tq) = split(&events);
    let rec = read_recording(&csv, None, None).expect("reads");
    assert_eq!(a.len(), rec.len());
    assert!(
        a.iter()
            .zip(&rec.accel[0].values)
            .all(|(x, y)| x.to_bits() == (*y as f32).to_bits())
    );
    assert_eq!(th, rec.angle_rad.clone().expect("angle"));
    assert_eq!(tq.len(), rec.len());
    assert_eq!(rejected_total(&peer.metrics), 0.0);
    let _ = timeout(Duration::from_secs(2), peer.session.close()).await;

    // Nobody listens: exit 1 with a message, within the connect timeout.
    let port = free_port().to_string();
    let ep = format!("tcp/127.0.0.1:{port}");
    let out = wait_exit(cyclomon(&[
        "replay",
        "--input",
        csv.to_str().expect("utf-8"),
        "--machine",
        "drive1",
        "--connect",
        &ep,
        "--connect-timeout-s",
        "1",
    ]))
    .await;
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no Zenoh peer reachable"));

    // A bad recording: 65; a bad flag: 64.
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "time_s,accel_m_s2\n0,abc\n").expect("write");
    let out = wait_exit(cyclomon(&[
        "replay",
        "--input",
        bad.to_str().expect("utf-8"),
        "--machine",
        "drive1",
    ]))
    .await;
    assert_eq!(
        out.status.code(),
        Some(65),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for args in [
        vec![
            "replay",
            "--input",
            "x.csv",
            "--machine",
            "drive1",
            "--rate",
            "-1",
        ],
        vec!["replay", "--input", "x.csv"],
        vec!["simulate", "--publish", "--machine", "Drive/1"],
    ] {
        let out = wait_exit(cyclomon(&args)).await;
        assert_eq!(out.status.code(), Some(64), "{args:?}");
    }
}
