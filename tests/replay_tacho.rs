//! `cyclomon replay` of a recording with a tacho (`tacho_v`) and no encoder, as a process,
//! into a loopback peer running the real ingest of a machine with `angle_source = "tacho"`:
//! every round arrives as an accelerometer batch and a `PulseBatch`, none is rejected, no
//! encoder batch is sent, and the pulse indices put back on the recording's sample axis are
//! exactly the square wave's rising edges. Multicast off, free ports, every wait bounded.

mod common;

use std::fmt::Write as _;
use std::time::Duration;

use common::IngestPeer;
use cyclomon::pipeline::SensorEvent;
use cyclomon::service::config::AngleSource;

const FS: f64 = 10_000.0;
const N: usize = 5_500;

async fn tacho_peer(pulses_per_rev: u32) -> IngestPeer {
    common::ingest_peer(|s| s.machines[0].angle_source = AngleSource::Tacho { pulses_per_rev })
        .await
}

/// A 0/5 V square wave: high for 40 samples from `first + k·period`. The detector's level is
/// the middle of the range, crossed half a sample before each high sample, so the edges are
/// exactly the first high samples.
fn edges(first: usize, period: usize) -> Vec<usize> {
    (first..N).step_by(period).collect()
}

/// Writes a CSV `time_s, accel_m_s2, tacho_v[, angle_rad]` of `N` samples at `FS`.
fn write_csv(path: &std::path::Path, high: &[usize], with_angle: bool) {
    let mut text = String::from("time_s,accel_m_s2,tacho_v");
    text.push_str(if with_angle { ",angle_rad\n" } else { "\n" });
    for i in 0..N {
        let v = if high.iter().any(|&e| i >= e && i < e + 40) {
            5.0
        } else {
            0.0
        };
        let accel = ((i % 37) as f64 - 18.0) * 0.125;
        write!(text, "{:.6},{accel},{v}", i as f64 / FS).expect("fmt");
        if with_angle {
            write!(text, ",{}", i as f64 * 1e-3).expect("fmt");
        }
        text.push('\n');
    }
    std::fs::write(path, text).expect("write csv");
}

async fn replay(args: &[&str]) -> std::process::Output {
    common::cyclomon_output(&[&["replay"], args].concat()).await
}

/// Checks the events of one replay of `N` samples in 0.1 s rounds: accel and pulse batches in
/// sequence, spanning every sample, with the expected edges; nothing else.
fn check_events(events: &[SensorEvent], ppr: u32, want_edges: &[usize]) {
    let (mut accel_seq, mut pulse_seq) = (0u64, 0u64);
    let (mut accel_samples, mut pulse_samples) = (0usize, 0usize);
    let mut got_edges = Vec::new();
    for e in events {
        match e {
            SensorEvent::Accel { channel: 0, batch } => {
                assert_eq!(batch.header.sequence, accel_seq);
                accel_seq += 1;
                accel_samples += batch.values.len();
            }
            SensorEvent::Pulses(b) => {
                assert_eq!(b.header.sequence, pulse_seq, "pulse sequence");
                pulse_seq += 1;
                assert_eq!(b.pulses_per_rev, ppr);
                // The rate is derived from time_s, so it may differ from FS in the last bit.
                assert!(
                    (b.header.sample_rate_hz - FS).abs() < 1e-6,
                    "{}",
                    b.header.sample_rate_hz
                );
                assert_eq!(b.header.sensor_id, "replay-tacho");
                // The batch spans the same samples as the accelerometer batch of its round.
                let expected_len = (N - pulse_samples).min(1000);
                assert_eq!(
                    b.sample_count as usize, expected_len,
                    "round {}",
                    b.header.sequence
                );
                got_edges.extend(
                    b.pulse_sample_index
                        .iter()
                        .map(|&i| pulse_samples + i as usize),
                );
                pulse_samples += b.sample_count as usize;
            }
            other => panic!("unexpected event {other:?}"),
        }
    }
    assert_eq!((accel_seq, pulse_seq), (6, 6));
    assert_eq!((accel_samples, pulse_samples), (N, N));
    assert_eq!(got_edges, want_edges);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_publishes_tacho_pulses_the_ingest_accepts() {
    let dir = tempfile::tempdir().expect("tmp");

    // Two pulses per revolution, one every 200 samples from sample 17 (some edges sit right
    // after a round's start, e.g. 1017 → index 17 of round 1), with an angle column too:
    // --tacho-ppr 2 publishes the tacho, not the encoder.
    let csv = dir.path().join("tacho2.csv");
    let want = edges(17, 200);
    write_csv(&csv, &want, true);
    let peer = tacho_peer(2).await;
    let out = replay(&[
        "--input",
        csv.to_str().expect("utf-8"),
        "--machine",
        "drive1",
        "--rate",
        "max",
        "--tacho-ppr",
        "2",
        "--connect",
        &peer.endpoint,
    ])
    .await;
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains(&format!("{} tacho pulses, 2 per revolution", want.len())),
        "{err}"
    );
    // 0.55 s at 10 kHz: five full rounds and a half one; accel + tacho each.
    let events = common::collect(&peer.queue, 12).await;
    check_events(&events, 2, &want);
    assert_eq!(common::rejected_total(&peer.metrics), 0.0);
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(peer.queue.events.try_recv().is_err(), "no encoder batch");
    common::close(&peer.session).await;

    // tacho_v and no angle_rad: the tacho is used without asking, 1 pulse per revolution;
    // an edge on the last sample of a round (999) stays in that round.
    let csv1 = dir.path().join("tacho1.csv");
    let want = edges(999, 1000);
    write_csv(&csv1, &want, false);
    let peer = tacho_peer(1).await;
    let out = replay(&[
        "--input",
        csv1.to_str().expect("utf-8"),
        "--machine",
        "drive1",
        "--rate",
        "0",
        "--quiet",
        "--connect",
        &peer.endpoint,
    ])
    .await;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let events = common::collect(&peer.queue, 12).await;
    check_events(&events, 1, &want);
    assert_eq!(common::rejected_total(&peer.metrics), 0.0);
    common::close(&peer.session).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tacho_flags_that_do_not_fit_the_recording_are_usage_errors() {
    let dir = tempfile::tempdir().expect("tmp");
    let csv = dir.path().join("enc.csv");
    let mut text = String::from("time_s,accel_m_s2,angle_rad\n");
    for i in 0..100 {
        writeln!(text, "{},{},{}", i as f64 / FS, 0.0, i as f64 * 1e-3).expect("fmt");
    }
    std::fs::write(&csv, text).expect("write");
    let path = csv.to_str().expect("utf-8");
    // A count that does not fit the recording names the file; one out of range is refused
    // as the flag is parsed.
    for (ppr, needles) in [
        ("2", ["no tacho_v column", "enc.csv"]),
        ("0", ["allowed an integer from 1 to 10000", "--tacho-ppr"]),
    ] {
        let out = replay(&["--input", path, "--machine", "drive1", "--tacho-ppr", ppr]).await;
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(64), "--tacho-ppr {ppr}: {err}");
        assert!(needles.iter().all(|n| err.contains(n)), "{err}");
    }
}
