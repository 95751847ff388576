//! The Python alarm client (`deploy/clients/cyclomon_alarms.py`) against cyclomon's own
//! encoder: its pure-Python protobuf reader must turn the bytes `codec::encode_alarm` /
//! `codec::encode_history` make into exactly the JSON object `cyclomon watch --json` prints
//! (`AlarmJson`), skip unknown fields, and refuse truncated or malformed bytes in one
//! stderr line; and, over loopback Zenoh, print protobuf and JSON alarms and the
//! `alarm/history` reply (`--history`) of a Rust peer that holds a daemon's liveliness
//! token, marked `"trust": "daemon"`, and drop the alarms a rival session forges
//! (issue 13.3).
//!
//! The Python is `CYCLOMON_TEST_PYTHON` (set by `scripts/test`: a virtualenv with
//! eclipse-zenoh), else the virtualenv `scripts/test` keeps in the user's cache, else
//! `python3` for the decoder checks, which need no Zenoh. The network check needs
//! eclipse-zenoh: it fails if `CYCLOMON_TEST_PYTHON` is set and lacks it, and is left out
//! with a note only when no such Python exists at all. Every wait is bounded.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::mpsc;

use common::{ChildGuard, WAIT, python_client, zenoh_python};
use cyclomon::service::codec;
use cyclomon::service::config::AlarmEncoding;
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Alarm, AlarmHistory, AlarmJson, AmplitudeScale, Level};
use cyclomon::service::{session, source};
use serde_json::Value;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

fn any_python() -> PathBuf {
    zenoh_python().unwrap_or_else(|| PathBuf::from("python3"))
}

/// Runs `cyclomon_alarms.py --decode [extra]` on `bytes`; returns (exit code, stdout, stderr).
fn decode(bytes: &[u8], extra: &[&str]) -> (Option<i32>, String, String) {
    let mut child = ChildGuard(
        Command::new(any_python())
            .arg(python_client())
            .arg("--decode")
            .args(extra)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("python3 runs (set CYCLOMON_TEST_PYTHON or run scripts/test)"),
    );
    // Written and closed: the decoder reads to the end of its input.
    child
        .0
        .stdin
        .take()
        .expect("stdin")
        .write_all(bytes)
        .expect("write stdin");
    let out = child.output_within(WAIT).expect("the decoder ends in time");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn json_of(a: &Alarm) -> Value {
    serde_json::to_value(AlarmJson::from(a)).expect("json")
}

fn lines_as_json(out: &str) -> Vec<Value> {
    out.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

fn full_alarm(seq: u64) -> Alarm {
    Alarm {
        machine: "drive1".into(),
        indicator: "housing_pin".into(),
        order: 58.0,
        suspects: vec!["housing_pin".into(), "disc_lobe".into()],
        level: Level::Danger as i32,
        previous_level: Level::Alert as i32,
        value: 0.123_456_789_012_345_6,
        alert: 1e-5,
        danger: 2.5e300,
        speed_hz: 24.75,
        torque_nm: f64::NAN,
        operating_point: "s25_t10 – µ".into(),
        block_start_ns: 1_765_000_000_123_456_789,
        block_end_ns: 1_765_000_001_123_456_789,
        calibration_id: "cal-2026-12".into(),
        scale: AmplitudeScale::CalibrationFile as i32,
        time_ns: 1_765_000_001_200_000_000 + seq as i64,
        reason: String::new(),
        alarm_sequence: seq,
        latched: true,
        operator: String::new(),
        cleared: Vec::new(),
        instance: "default".into(),
        daemon_zid: "0123456789abcdef".into(),
        evidence: vec![
            cyclomon::service::proto::Evidence {
                indicator: "comb_disc_lobe".into(),
                level: Level::Danger as i32,
                value: 2.5,
                alert: 1.0,
                danger: 2.0,
                over_alert_db: 7.958800173440752,
            },
            cyclomon::service::proto::Evidence {
                indicator: "env_disc_lobe".into(),
                level: Level::Alert as i32,
                value: f64::NAN,
                alert: 1.0,
                danger: 2.0,
                over_alert_db: 1.5,
            },
        ],
        score: 7.958800173440752,
        explanation: "disc_lobe and output_roller strike at the same angles".into(),
        locations: vec![cyclomon::service::proto::Location {
            family: "housing_pin".into(),
            index: 7,
            candidates: vec![7, 27, 300],
            angle_deg: 36.5,
            confidence: f64::INFINITY,
            statistic: 48.25,
            limit: 12.6,
            false_alarm: 1e-3,
            averages: 435,
            period_revs: 1,
            healthy: "reference".into(),
        }],
    }
}

fn machine_alarm() -> Alarm {
    Alarm {
        machine: "drive-2".into(),
        indicator: "machine".into(),
        level: Level::NotOk as i32,
        previous_level: Level::Inactive as i32,
        value: f64::NAN,
        alert: f64::NAN,
        danger: f64::INFINITY,
        speed_hz: 0.0,
        torque_nm: -12.5,
        block_start_ns: -5,
        block_end_ns: i64::MIN,
        time_ns: i64::MAX,
        scale: AmplitudeScale::Learning as i32,
        reason: "encoder_stalled".into(),
        alarm_sequence: u64::MAX,
        ..Default::default()
    }
}

fn protobuf(a: &Alarm) -> Vec<u8> {
    codec::encode_alarm(a, AlarmEncoding::Protobuf).0
}

#[test]
fn the_python_decoder_reads_the_crates_protobuf_alarms() {
    // Every field set (two suspects, NaN torque, non-ASCII text, latched), a machine-wide
    // alarm with negative and extreme integers and non-finite limits, and an empty one
    // (all proto3 defaults).
    for a in [full_alarm(7), machine_alarm(), Alarm::default()] {
        let (code, out, err) = decode(&protobuf(&a), &[]);
        assert_eq!(code, Some(0), "{err}");
        assert_eq!(lines_as_json(&out), vec![json_of(&a)], "{a:?}");
    }
}

#[test]
fn the_python_decoder_skips_unknown_fields_and_keeps_the_last_value() {
    let a = full_alarm(3);
    let mut bytes = protobuf(&a);
    // Fields a newer schema might add, of every wire type: 30 varint (a 10-byte one),
    // 31 fixed64, 32 length-delimited, 33 fixed32, 34 an empty group.
    bytes.extend([0xf0, 0x01]);
    bytes.extend([0xff; 9]);
    bytes.push(0x01);
    bytes.extend([0xf9, 0x01, 1, 2, 3, 4, 5, 6, 7, 8]);
    bytes.extend([0x82, 0x02, 3, b'a', b'b', b'c']);
    bytes.extend([0x8d, 0x02, 1, 2, 3, 4]);
    bytes.extend([0x93, 0x02, 0x94, 0x02]);
    // A repeated non-repeated field: the last one wins (protobuf rule); field 2 = indicator.
    bytes.extend([0x12, 4, b'm', b'e', b's', b'h']);
    let (code, out, err) = decode(&bytes, &[]);
    assert_eq!(code, Some(0), "{err}");
    let mut want = json_of(&a);
    want["indicator"] = "mesh".into();
    assert_eq!(lines_as_json(&out), vec![want]);
}

#[test]
fn the_python_decoder_reads_an_alarm_history() {
    let history = AlarmHistory {
        machine: "drive1".into(),
        alarms: vec![full_alarm(1), machine_alarm(), full_alarm(2)],
    };
    let (bytes, enc) = codec::encode_history(&history, AlarmEncoding::Protobuf);
    assert_eq!(
        enc.to_string(),
        "application/protobuf;cyclomon.v1.AlarmHistory"
    );
    let (code, out, err) = decode(&bytes, &["--history"]);
    assert_eq!(code, Some(0), "{err}");
    let want: Vec<Value> = history.alarms.iter().map(json_of).collect();
    assert_eq!(lines_as_json(&out), want);
}

#[test]
fn truncated_or_malformed_bytes_give_one_line_on_stderr() {
    let good = protobuf(&full_alarm(9));
    let mut wrong_wire = vec![0x08, 0x01]; // field 1 (machine, a string) as a varint
    wrong_wire.extend(&good);
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("cut in a string", good[..5].to_vec(), "announced"),
        ("cut in a double", vec![0x19, 1, 2, 3], "truncated 64-bit"),
        ("unended varint", vec![0x28, 0x80, 0x80], "truncated varint"),
        (
            "varint over 10 bytes",
            [vec![0x28], vec![0x80; 11]].concat(),
            "longer than",
        ),
        ("field number 0", vec![0x00, 0x01], "field number 0"),
        ("wire type 7", vec![0x0f], "wire type 7"),
        ("wrong wire type", wrong_wire, "expected length-delimited"),
        ("bad UTF-8", vec![0x0a, 2, 0xff, 0xfe], "UTF-8"),
        ("unclosed group", vec![0x93, 0x02, 0x08, 0x01], "not closed"),
    ];
    for (what, bytes, detail) in cases {
        let (code, out, err) = decode(&bytes, &[]);
        assert_eq!(code, Some(65), "{what}: {out} {err}");
        assert!(out.is_empty(), "{what}: printed {out}");
        assert_eq!(err.lines().count(), 1, "{what}: {err}");
        assert!(
            err.contains("malformed") && err.contains(detail),
            "{what}: {err}"
        );
    }
}

/// Reads the client's stderr on a thread; `listening` is sent once it subscribed.
fn read_stderr(stderr: std::process::ChildStderr) -> (mpsc::Receiver<()>, mpsc::Receiver<String>) {
    let (ltx, lrx) = mpsc::channel();
    let (etx, erx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if line.starts_with("listening on") {
                let _ = ltx.send(());
            }
            let _ = etx.send(line);
        }
    });
    (lrx, erx)
}

/// Every stderr line up to the end of the stream (bounded wait per line).
fn drain(errors: &mpsc::Receiver<String>) -> String {
    let mut lines = Vec::new();
    while let Ok(l) = errors.recv_timeout(WAIT) {
        lines.push(l);
    }
    lines.join("\n")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_client_prints_protobuf_json_and_history_alarms_from_zenoh() {
    let Some(python) = zenoh_python() else {
        eprintln!(
            "NOTE: no Python with eclipse-zenoh (CYCLOMON_TEST_PYTHON unset, no cached \
             virtualenv): the Zenoh check of the Python client is left out; scripts/test runs it"
        );
        return;
    };
    let (daemon, endpoint) = common::open_peer().await;
    let topics = Topics::new("cyclomon");
    // The test peer stands in for the daemon: its token, and alarms that name it.
    let _token = common::declare_daemon_token(&daemon, "cyclomon", "default").await;
    let mine = |a: Alarm| common::from_daemon(a, &daemon, "default");
    let believed = |a: &Alarm| {
        let mut v = json_of(&mine(a.clone()));
        v["trust"] = "daemon".into();
        v
    };

    // The history queryable answers with alarms 1 and 2, as protobuf.
    let history = AlarmHistory {
        machine: "drive1".into(),
        alarms: vec![mine(full_alarm(1)), mine(full_alarm(2))],
    };
    let (hist_bytes, hist_enc) = codec::encode_history(&history, AlarmEncoding::Protobuf);
    let queryable = daemon
        .declare_queryable(topics.alarm_history("drive1"))
        .callback(move |query| {
            let _ = query
                .reply(query.key_expr().clone(), hist_bytes.clone())
                .encoding(hist_enc.clone())
                .wait();
        })
        .await
        .expect("queryable");

    let mut child = ChildGuard(
        Command::new(&python)
            .arg(python_client())
            .args(["--connect", &endpoint, "--machine", "drive1", "--history"])
            .args(["--count", "4", "--timeout", "25"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn the Python client"),
    );
    let (listening, errors) = read_stderr(child.0.stderr.take().expect("stderr"));
    let listening = tokio::task::spawn_blocking(move || listening.recv_timeout(WAIT).is_ok())
        .await
        .expect("join");
    assert!(listening, "the client subscribes: {}", drain(&errors));
    let alarm_key = topics.alarm("drive1");
    assert!(
        source::wait_subscribed(&daemon, &alarm_key, WAIT).await,
        "the client's subscription reaches the daemon side"
    );

    // A rival session forges two alarms: one copying the daemon's instance and session id
    // (its source info betrays it), one naming no daemon. Neither is printed; each is named
    // on stderr before the daemon's own come.
    let rival = common::open_client(&endpoint).await;
    let mut forged = mine(full_alarm(90));
    forged.indicator = "forged_copy".into();
    let mut anonymous = full_alarm(91);
    anonymous.indicator = "forged_anonymous".into();
    anonymous.instance.clear();
    anonymous.daemon_zid.clear();
    let mut seen = Vec::new();
    for a in [&forged, &anonymous] {
        session::put_alarm(&rival, &alarm_key, a, AlarmEncoding::Protobuf)
            .await
            .expect("put the forged alarm");
    }
    for needle in ["forged_copy", "forged_anonymous"] {
        let found = tokio::task::block_in_place(|| {
            while let Ok(l) = errors.recv_timeout(WAIT) {
                let hit = l.contains("dropped an alarm") && l.contains(needle);
                seen.push(l);
                if hit {
                    return true;
                }
            }
            false
        });
        assert!(found, "the client drops {needle}:\n{}", seen.join("\n"));
    }
    let dropped = seen.join("\n");
    assert!(
        dropped.contains(&format!("sent by session {}", rival.zid())),
        "{dropped}"
    );
    assert!(dropped.contains("names no daemon session"), "{dropped}");

    // Live: a malformed protobuf (skipped with a note), alarm 2 again (already printed from
    // the history), alarm 3 as protobuf, alarm 4 as JSON, and another machine's alarm (not
    // subscribed).
    let mut other = mine(full_alarm(5));
    other.machine = "drive9".into();
    let mut json_alarm = mine(machine_alarm());
    json_alarm.machine = "drive1".into();
    json_alarm.alarm_sequence = 4;
    // Same priority as `put_alarm`: samples of different priorities may overtake each other.
    daemon
        .put(alarm_key.as_str(), vec![0x0a, 0x10, b'x'])
        .encoding(codec::protobuf_encoding("cyclomon.v1.Alarm"))
        .priority(Priority::InteractiveHigh)
        .congestion_control(CongestionControl::Block)
        .await
        .expect("put");
    for (key, a, form) in [
        (&alarm_key, mine(full_alarm(2)), AlarmEncoding::Protobuf),
        (&topics.alarm("drive9"), other, AlarmEncoding::Protobuf),
        (&alarm_key, mine(full_alarm(3)), AlarmEncoding::Protobuf),
        (&alarm_key, json_alarm.clone(), AlarmEncoding::Json),
    ] {
        session::put_alarm(&daemon, key, &a, form)
            .await
            .expect("put alarm");
    }

    let out = child
        .output_within_async(WAIT)
        .await
        .expect("the client exits in time");
    let err = format!("{dropped}\n{}", drain(&errors));
    assert_eq!(out.status.code(), Some(0), "{err}");
    let got = lines_as_json(&String::from_utf8_lossy(&out.stdout));
    let want = vec![
        believed(&full_alarm(1)),
        believed(&full_alarm(2)),
        believed(&full_alarm(3)),
        believed(&json_alarm),
    ];
    assert_eq!(got, want, "stderr: {err}");
    assert!(
        err.contains("history: 2 alarm(s) from cyclomon/drive1/alarm/history"),
        "{err}"
    );
    let notes: Vec<&str> = err.lines().filter(|l| l.contains("malformed")).collect();
    assert_eq!(notes.len(), 1, "{err}");
    assert!(
        notes[0].starts_with("cyclomon/drive1/alarm: protobuf"),
        "{err}"
    );
    drop(queryable);
    common::close(&rival).await;
    common::close(&daemon).await;
}
