//! The `cyclomon` binary as a service: `cyclomon run` under a fake systemd (a datagram
//! socket in `NOTIFY_SOCKET`) reports READY=1, STATUS=, WATCHDOG=1 and STOPPING=1 and exits
//! 0 on SIGTERM within its grace time; SIGHUP applies a new `thresholds.alert` in place
//! (new limits, calibration version bumped) and refuses a broken file (process up, stderr
//! names the key, old limits kept), with READY=1 after each reload; `cyclomon demo --json`
//! prints the housing-pin alarm only after the fault onset and exits 0; and the Python
//! client (`deploy/clients/cyclomon_alarms.py`, eclipse-zenoh) prints a raised alarm of a
//! running `cyclomon run` fed by `cyclomon simulate --publish`.
//!
//! Child processes are killed when a test fails (a guard), every wait is bounded, every
//! port is a free loopback port. Signals are sent with `kill(1)`. Times are wall-clock
//! unless called machine time (the publishers run at 50 × real time).

mod common;

use std::io::{BufRead, BufReader};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::{ChildGuard, DAEMON_WAIT, Lines, WAIT, free_port};
use cyclomon::service::codec;
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::Status;
use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_cyclomon");

/// A fake systemd notification socket.
struct NotifySocket {
    sock: UnixDatagram,
    path: PathBuf,
    /// Every message received so far, in order.
    seen: Vec<String>,
}

impl NotifySocket {
    fn bind(dir: &Path) -> Self {
        let path = dir.join("notify.sock");
        let sock = UnixDatagram::bind(&path).expect("bind the notify socket");
        sock.set_read_timeout(Some(Duration::from_millis(100)))
            .expect("timeout");
        Self {
            sock,
            path,
            seen: Vec::new(),
        }
    }

    /// Waits (at most `wait`) for a message with the assignment line `line` (e.g.
    /// `READY=1`) or, when `line` ends in `=`, one starting so; returns the message.
    fn expect(&mut self, line: &str, wait: Duration) -> String {
        let mut buf = [0u8; 4096];
        // The socket's read timeout paces the polls.
        let got = common::wait_until(wait, Duration::ZERO, || {
            let n = self.sock.recv(&mut buf).ok()?;
            let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
            self.seen.push(msg.clone());
            let hit = msg.lines().any(|l| {
                if line.ends_with('=') {
                    l.starts_with(line)
                } else {
                    l == line
                }
            });
            hit.then_some(msg)
        });
        got.unwrap_or_else(|| panic!("no {line} within {wait:?}; received {:#?}", self.seen))
    }
}

/// A config file: the daemon listens on `zenoh_port`, serves metrics on a free port.
fn write_config(path: &Path, zenoh_port: u16, extra: &str) {
    let metrics = free_port();
    let text = format!(
        "[zenoh]\nlisten = [\"tcp/127.0.0.1:{zenoh_port}\"]\n\
         [metrics]\nbind = \"127.0.0.1:{metrics}\"\n\
         [logging]\nlevel = \"info,zenoh=warn\"\n{extra}\n"
    );
    std::fs::write(path, text).expect("write config");
}

fn run_daemon(config: &Path, notify: Option<&Path>) -> (ChildGuard, Lines) {
    let mut cmd = Command::new(BIN);
    cmd.args(["run", "--config"])
        .arg(config)
        .args(["--grace-s", "5"])
        .env_remove("RUST_LOG")
        .env_remove("WATCHDOG_PID")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for (k, _) in std::env::vars() {
        if k.starts_with("CYCLOMON__") {
            cmd.env_remove(k);
        }
    }
    match notify {
        Some(p) => {
            cmd.env("NOTIFY_SOCKET", p).env("WATCHDOG_USEC", "2000000");
        }
        None => {
            cmd.env_remove("NOTIFY_SOCKET").env_remove("WATCHDOG_USEC");
        }
    }
    let mut child = cmd.spawn().expect("spawn cyclomon run");
    let lines = Lines::follow(child.stderr.take().expect("stderr"));
    (ChildGuard(child), lines)
}

#[test]
fn run_under_systemd_reports_ready_status_watchdog_and_stops_on_sigterm() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("cyclomon.toml");
    write_config(&config, free_port(), "");
    let mut sd = NotifySocket::bind(dir.path());
    let (mut child, stderr) = run_daemon(&config, Some(&sd.path));

    let ready = sd.expect("READY=1", DAEMON_WAIT);
    let status = if ready.contains("STATUS=") {
        ready
    } else {
        sd.expect("STATUS=", WAIT)
    };
    assert!(status.contains("drive1"), "{status}");
    // WatchdogSec = 2 s: a ping every second while the workers beat.
    let t = Instant::now();
    sd.expect("WATCHDOG=1", Duration::from_secs(3));
    sd.expect("WATCHDOG=1", Duration::from_secs(3));
    assert!(t.elapsed() < Duration::from_secs(4), "{:?}", t.elapsed());
    assert!(child.is_running(), "{}", stderr.text());

    child.signal("TERM");
    sd.expect("STOPPING=1", Duration::from_secs(5));
    let st = child
        .wait_for(Duration::from_secs(5 + 2))
        .unwrap_or_else(|| panic!("exits within the grace time; stderr:\n{}", stderr.text()));
    assert_eq!(st.code(), Some(0), "stderr:\n{}", stderr.text());
    assert!(
        !sd.seen.iter().any(|m| m.contains("ERRNO=")),
        "{:#?}",
        sd.seen
    );
}

/// The status of drive1, asked over Zenoh (bounded).
async fn status(s: &zenoh::Session, topics: &Topics) -> Option<Status> {
    let replies = s
        .get(topics.status("drive1"))
        .timeout(Duration::from_secs(3))
        .await
        .ok()?;
    let reply = tokio::time::timeout(Duration::from_secs(5), replies.recv_async())
        .await
        .ok()?
        .ok()?;
    let sample = reply.result().ok()?;
    codec::decode_status(&sample.encoding().to_string(), &sample.payload().to_bytes()).ok()
}

/// (calibration id, alert ÷ danger limit per indicator) once every indicator has finite
/// limits. The limits themselves follow each block's noise floor (both are raised by the
/// same factor), their ratio is the configured one: 10^((alert dB − danger dB)/20).
fn limits(st: &Status) -> Option<(String, Vec<(String, f64)>)> {
    let l: Vec<(String, f64)> = st
        .indicators
        .iter()
        .map(|i| (i.indicator.clone(), i.alert / i.danger))
        .collect();
    (!l.is_empty() && l.iter().all(|(_, r)| r.is_finite() && *r > 0.0))
        .then(|| (st.calibration_id.clone(), l))
}

fn ratios_are(l: &[(String, f64)], alert_db: f64, danger_db: f64) -> bool {
    let want = 10f64.powf((alert_db - danger_db) / 20.0);
    l.iter().all(|(_, r)| (r - want).abs() < 1e-6 * want)
}

/// Polls the status until `pred` holds for its limits (bounded by [`DAEMON_WAIT`]: the
/// limits come from a calibration on the streamed data).
async fn limits_where(
    s: &zenoh::Session,
    topics: &Topics,
    what: &str,
    pred: impl Fn(&(String, Vec<(String, f64)>)) -> bool,
) -> (String, Vec<(String, f64)>) {
    let mut last = None;
    let found = common::wait_until_async(DAEMON_WAIT, Duration::from_millis(200), async || {
        let st = status(s, topics).await?;
        if let Some(l) = limits(&st)
            && pred(&l)
        {
            return Some(l);
        }
        last = Some(st);
        None
    })
    .await;
    found.unwrap_or_else(|| panic!("status never showed {what}; last {last:#?}"))
}

/// `cyclomon simulate --publish` into `endpoint` for `seconds` of machine time at rate 50.
fn simulate(endpoint: &str, seconds: u32, fault: Option<&str>) -> ChildGuard {
    let mut cmd = Command::new(BIN);
    cmd.args(["simulate", "--publish", "--machine", "drive1"])
        .args(["--speed", "4", "--torque", "20", "--snr-db", "20"])
        .args(["--seconds", &seconds.to_string(), "--rate", "50"])
        .args(["--connect", endpoint, "--connect-timeout-s", "20"])
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    if let Some(f) = fault {
        cmd.args(["--fault", f]);
    }
    ChildGuard(cmd.spawn().expect("spawn cyclomon simulate"))
}

/// Runs a client command to its end (bounded): exit code, stdout, stderr.
fn client(args: &[&str]) -> (Option<i32>, String, String) {
    let mut child = Command::new(BIN);
    child
        .args(args)
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = child.spawn().expect("spawn a client");
    let out = Lines::follow(child.stdout.take().expect("stdout"));
    let err = Lines::follow(child.stderr.take().expect("stderr"));
    let mut child = ChildGuard(child);
    let st = child
        .wait_for(DAEMON_WAIT)
        .unwrap_or_else(|| panic!("{args:?} ends; stderr:\n{}", err.text()));
    std::thread::sleep(Duration::from_millis(100));
    (st.code(), out.text(), err.text())
}

/// Issue 12: a publisher to a machine no daemon knows, or whose batches the daemon
/// refuses, no longer exits 0; `status` tells an unknown machine and an absent daemon from
/// each other, and shows what ingest did with each stream.
#[test]
fn publishers_and_status_say_what_the_daemon_made_of_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("cyclomon.toml");
    let port = free_port();
    write_config(&config, port, "");
    let (mut daemon, stderr) = run_daemon(&config, None);
    assert!(
        stderr.shows_within("cyclomon is ready.", DAEMON_WAIT),
        "{}",
        stderr.text()
    );
    let ep = format!("tcp/127.0.0.1:{port}");
    let publish = |machine: &str, extra: &[&str]| {
        let mut args = vec![
            "simulate",
            "--publish",
            "--machine",
            machine,
            "--seconds",
            "2",
        ];
        args.extend([
            "--rate",
            "max",
            "--connect",
            &ep,
            "--connect-timeout-s",
            "20",
        ]);
        args.extend(extra);
        client(&args)
    };

    let (code, _, err) = publish("nosuch", &[]);
    assert_eq!(code, Some(64), "{err}");
    assert!(
        err.contains("no daemon knows machine \"nosuch\"") && err.contains("drive1"),
        "{err}"
    );

    // drive1 has no torque stream: every torque batch is refused, and the publisher says so.
    let (code, _, err) = publish("drive1", &["--torque-stream"]);
    assert_eq!(code, Some(65), "{err}");
    assert!(
        err.contains("torque stream") && err.contains("unexpected_stream"),
        "{err}"
    );

    let (code, _, err) = publish("drive1", &[]);
    assert_eq!(code, Some(0), "{err}");

    let (code, out, err) = client(&["status", "--machine", "drive1", "--connect", &ep]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("stream accel"), "{out}");
    assert!(
        out.contains("stream torque") && out.contains("unexpected_stream"),
        "{out}"
    );
    let (code, _, err) = client(&["status", "--machine", "nosuch", "--connect", &ep]);
    assert_eq!(code, Some(64), "{err}");
    assert!(err.contains("do not know it"), "{err}");

    daemon.signal("TERM");
    assert!(
        daemon.wait_for(Duration::from_secs(8)).is_some(),
        "{}",
        stderr.text()
    );
    let (code, _, err) = client(&["status", "--connect", &ep, "--timeout-s", "1"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("no daemon is alive"), "{err}");
}

/// Issue 12: `watch` with no daemon says so instead of waiting without a word, and says
/// when the daemon comes and goes (its liveliness token).
#[test]
fn watch_says_when_no_daemon_is_alive_and_when_one_comes_and_goes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("cyclomon.toml");
    let port = free_port();
    write_config(&config, port, "");
    // watch is up first and keeps trying the daemon's endpoint.
    let mut cmd = Command::new(BIN);
    cmd.args(["watch", "--connect", &format!("tcp/127.0.0.1:{port}")])
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().expect("spawn watch");
    let watch = Lines::follow(child.stderr.take().expect("stderr"));
    let _watch = ChildGuard(child);
    assert!(
        watch.shows_within("no cyclomon daemon is alive", WAIT),
        "{}",
        watch.text()
    );
    let (mut daemon, stderr) = run_daemon(&config, None);
    assert!(
        watch.shows_within("daemon default is alive", DAEMON_WAIT),
        "watch:\n{}\ndaemon:\n{}",
        watch.text(),
        stderr.text()
    );
    daemon.signal("TERM");
    assert!(
        daemon.wait_for(Duration::from_secs(8)).is_some(),
        "{}",
        stderr.text()
    );
    assert!(
        watch.shows_within("daemon default has gone", WAIT),
        "{}",
        watch.text()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_applies_new_thresholds_in_place_and_refuses_a_broken_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("cyclomon.toml");
    let port = free_port();
    let endpoint = common::loopback(port);
    write_config(&config, port, "[thresholds]\nalert = \"3 dB\"\n");
    let mut sd = NotifySocket::bind(dir.path());
    let (mut child, stderr) = run_daemon(&config, Some(&sd.path));
    sd.expect("READY=1", DAEMON_WAIT);

    let topics = Topics::new("cyclomon");
    let client = common::open_client(&endpoint).await;
    let feed = simulate(&endpoint, 1800, None);

    let (id1, before) = limits_where(&client, &topics, "a first calibration", |(id, l)| {
        id.ends_with("-v1") && ratios_are(l, 3.0, 12.0)
    })
    .await;

    // A new alert factor: 3 dB → 6 dB (danger stays 12 dB).
    write_config(&config, port, "[thresholds]\nalert = \"6 dB\"\n");
    child.signal("HUP");
    sd.expect("RELOADING=1", WAIT);
    sd.expect("READY=1", WAIT);
    let stem = id1.trim_end_matches("-v1").to_string();
    let want = format!("{stem}-v2");
    let (id2, after) = limits_where(&client, &topics, "the new limits", |(id, l)| {
        id == &want && ratios_are(l, 6.0, 12.0)
    })
    .await;
    assert_eq!(after.len(), before.len());
    assert!(child.is_running(), "{}", stderr.text());

    // A broken file: refused, the process stays, the key is named, the limits stay.
    std::fs::write(
        &config,
        std::fs::read_to_string(&config)
            .expect("read")
            .replace("alert = \"6 dB\"", "alert = \"loud\""),
    )
    .expect("rewrite");
    child.signal("HUP");
    sd.expect("RELOADING=1", WAIT);
    sd.expect("READY=1", WAIT);
    assert!(
        stderr.show("thresholds.alert"),
        "stderr names the bad key:\n{}",
        stderr.text()
    );
    assert!(stderr.text().contains("refused"), "{}", stderr.text());
    // Let a few blocks pass (a block every ~0.2 s at rate 50): nothing changes.
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!(child.is_running(), "{}", stderr.text());
    let (id3, kept) = limits_where(&client, &topics, "the same limits", |_| true).await;
    assert_eq!(id3, id2);
    assert!(ratios_are(&kept, 6.0, 12.0), "{kept:?}");

    drop(feed);
    common::close(&client).await;
    child.signal("TERM");
    let st = child.wait_for(Duration::from_secs(8)).expect("stops");
    assert_eq!(st.code(), Some(0), "{}", stderr.text());
}

#[test]
fn demo_prints_the_housing_pin_alarm_after_the_fault_onset_and_exits_0() {
    let t0 = cyclomon::service::clock::now_ns();
    let mut cmd = Command::new(BIN);
    cmd.args(["demo", "--seconds", "300", "--rate", "50", "--json"])
        .env_remove("RUST_LOG")
        .env(
            "CYCLOMON__METRICS__BIND",
            format!("127.0.0.1:{}", free_port()),
        )
        .env(
            "CYCLOMON__ZENOH__LISTEN",
            format!("tcp/127.0.0.1:{}", free_port()),
        )
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut child = cmd.spawn().expect("spawn demo");
    let stdout = Lines::follow(child.stdout.take().expect("stdout"));
    let stderr = Lines::follow(child.stderr.take().expect("stderr"));
    let mut child = ChildGuard(child);
    let st = child
        .wait_for(Duration::from_secs(90))
        .unwrap_or_else(|| panic!("demo ends; stderr:\n{}", stderr.text()));
    // The reader threads get the rest of the output.
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(st.code(), Some(0), "stderr:\n{}", stderr.text());
    let out = stdout.text();
    let alarms: Vec<Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    let raised = |a: &Value| matches!(a["level"].as_str(), Some("alert" | "danger"));
    let first = alarms
        .iter()
        .find(|a| raised(a))
        .unwrap_or_else(|| panic!("a raised alarm; stdout:\n{out}"));
    let pin = alarms
        .iter()
        .find(|a| {
            raised(a)
                && a["suspects"]
                    .as_array()
                    .is_some_and(|s| s.iter().any(|x| x == "housing_pin"))
        })
        .unwrap_or_else(|| panic!("a raised alarm naming housing_pin; stdout:\n{out}"));
    assert_eq!(pin["machine"], "drive1");
    // Machine time of the first raised alarm's block end. The stream's stamps never run
    // ahead of the clock: 300 s at rate 50 start 300 × (1 − 1/50) = 294 s before the demo's
    // start, which is just after t0, so this over-estimates by at most the process start;
    // the fault begins at 120 s.
    let lead_ns = (300.0 * (1.0 - 1.0 / 50.0) * 1e9) as i64;
    let end = first["block_end_ns"].as_i64().expect("block_end_ns");
    let machine_s = (end - (t0 - lead_ns)) as f64 / 1e9;
    assert!(
        machine_s >= 120.0,
        "first raised alarm at {machine_s:.1} s of machine time: {first}"
    );
    assert!(machine_s <= 300.0, "{first}");
}

#[test]
fn the_python_client_prints_a_raised_alarm_of_a_running_daemon() {
    let Some(python) = common::zenoh_python() else {
        eprintln!(
            "NOTE: no Python with eclipse-zenoh (CYCLOMON_TEST_PYTHON unset, no cached \
             virtualenv): the Python client check is left out; scripts/test runs it"
        );
        return;
    };
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("cyclomon.toml");
    let port = free_port();
    let endpoint = common::loopback(port);
    write_config(&config, port, "");
    let mut sd = NotifySocket::bind(dir.path());
    let (_daemon, daemon_err) = run_daemon(&config, Some(&sd.path));
    sd.expect("READY=1", DAEMON_WAIT);

    let mut py = Command::new(&python)
        .arg(common::python_client())
        .args([
            "--connect",
            &endpoint,
            "--machine",
            "drive1",
            "--timeout",
            "80",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn the Python client");
    let (tx, rx) = mpsc::channel::<String>();
    let out = py.stdout.take().expect("stdout");
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let py_err = Lines::follow(py.stderr.take().expect("stderr"));
    let py = ChildGuard(py);
    assert!(
        py_err.show("listening on"),
        "the client subscribes: {}",
        py_err.text()
    );

    let _feed = simulate(&endpoint, 300, Some("housing_pin:severity=40:onset=60"));
    let deadline = Instant::now() + DAEMON_WAIT;
    let mut seen = Vec::new();
    let alarm = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(line) = rx.recv_timeout(left) else {
            panic!(
                "no raised alarm from the Python client; lines {seen:#?}\nclient stderr:\n{}\ndaemon stderr:\n{}",
                py_err.text(),
                daemon_err.text()
            );
        };
        let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}"));
        if matches!(v["level"].as_str(), Some("alert" | "danger"))
            && v["suspects"]
                .as_array()
                .is_some_and(|s| s.iter().any(|x| x == "housing_pin"))
        {
            break v;
        }
        seen.push(line);
    };
    assert_eq!(alarm["machine"], "drive1");
    let (value, alert) = (alarm["value"].as_f64(), alarm["alert"].as_f64());
    assert!(value.zip(alert).is_some_and(|(v, a)| v > a), "{alarm}");
    drop(py);
}
