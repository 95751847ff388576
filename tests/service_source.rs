//! Sensor sources over loopback Zenoh (multicast off, free ports, every wait bounded):
//! the simulator and a recording published at `--rate max` into a peer running the real
//! ingest — every batch arrives, none rejected, no gap, values bit for bit; and the
//! `simulate --publish` / `replay` commands as processes.

mod common;

use std::process::Command;
use std::time::Duration;

use common::{IngestPeer, WAIT};
use cyclomon::drive::DriveGeometry;
use cyclomon::io::read::read_recording;
use cyclomon::model::SimConfig;
use cyclomon::model::simulator::Simulator;
use cyclomon::pipeline::SensorEvent;
use cyclomon::service::config::TorqueSource;
use cyclomon::service::keys::Topics;
use cyclomon::service::source::{self, Rate, SimSource, StreamConfig, ZenohSink};
use tokio::time::timeout;

/// A peer running the real ingest, with the torque streamed when `torque`.
async fn test_peer(torque: bool) -> IngestPeer {
    common::ingest_peer(|s| {
        if torque {
            s.machines[0].torque = TorqueSource::Stream { initial_nm: 0.0 };
        }
    })
    .await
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
    let client = common::open_client(&peer.endpoint).await;
    source::wait_connected(&client, &peer.endpoint, WAIT)
        .await
        .expect("connected");
    let topics = Topics::new("cyclomon");
    assert!(source::wait_subscribed(&client, &topics.accel("drive1", "a1"), WAIT).await);
    let stream = StreamConfig {
        topics,
        machine: "drive1".into(),
        accel_channels: vec!["a1".into()],
        sensor_prefix: "test".into(),
        batch_s: 0.1,
        rate: Rate::Max,
        start_ns: 1_700_000_000_000_000_000,
        behind_clock: false,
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
    let events = common::collect(&peer.queue, 60).await;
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
    assert_eq!(common::rejected_total(&peer.metrics), 0.0);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(peer.queue.events.try_recv().is_err(), "nothing more");
    common::close(&client).await;
    common::close(&peer.session).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_publish_as_a_process() {
    let peer = test_peer(false).await;
    let out = common::cyclomon_output(&[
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
    ])
    .await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let events = common::collect(&peer.queue, 20).await;
    let (a, th, tq) = split(&events);
    assert_eq!((a.len(), th.len(), tq.len()), (20_000, 20_000, 0));
    let mut cfg = SimConfig::table2();
    cfg.snr_db = Some(20.0);
    cfg.seed = 7;
    cfg.samples = 20_000;
    // A drive that has been running (the stream carries no start-up ringing).
    let mut reference = Simulator::new_running(&DriveGeometry::fca25g29(), &cfg).expect("sim");
    let (mut ra, mut rth) = (vec![0.0; 20_000], vec![0.0; 20_000]);
    reference.next_batch(20_000, &mut ra, &mut rth);
    assert!(
        a.iter()
            .zip(&ra)
            .all(|(x, y)| x.to_bits() == (*y as f32).to_bits())
    );
    assert_eq!(common::rejected_total(&peer.metrics), 0.0);
    common::close(&peer.session).await;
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
    let out = common::cyclomon_output(&[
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
    ])
    .await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // 0.55 s at 20 kHz: five full batches and a half one, three streams.
    let events = common::collect(&peer.queue, 18).await;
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
    assert_eq!(common::rejected_total(&peer.metrics), 0.0);
    common::close(&peer.session).await;

    // Nobody listens: exit 1 with a message, within the connect timeout.
    let ep = common::loopback(common::free_port());
    let out = common::cyclomon_output(&[
        "replay",
        "--input",
        csv.to_str().expect("utf-8"),
        "--machine",
        "drive1",
        "--connect",
        &ep,
        "--connect-timeout-s",
        "1",
    ])
    .await;
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no Zenoh peer reachable"));

    // A bad recording: 65; a bad flag: 64.
    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "time_s,accel_m_s2\n0,abc\n").expect("write");
    let out = common::cyclomon_output(&[
        "replay",
        "--input",
        bad.to_str().expect("utf-8"),
        "--machine",
        "drive1",
    ])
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
        let out = common::cyclomon_output(&args).await;
        assert_eq!(out.status.code(), Some(64), "{args:?}");
    }
}
