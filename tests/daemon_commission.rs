//! Issue 10 items 4 and 6: the real `cyclomon run` commissioning a machine over loopback
//! Zenoh, fed by `cyclomon simulate --publish` — learning (progress in the status, the
//! text of `cyclomon status` and the metric) → stopped in the middle and started again
//! (the progress is kept) → calibrated (the learned file written next to the state, the
//! switch announced in the log, the status and an event on the alarm topic) → the file
//! loadable by `cyclomon validate` and `cyclomon analyze --calibration` → a third start
//! uses it without learning again, and a faulty drive raises an alarm judged against it.
//! Also: a machine on a calibration file keeps it when SIGHUP brings a bad file (log and
//! status say so).
//!
//! Children are killed when a test fails (a guard), every wait is bounded, every port a
//! free loopback port. The publishers run at 50 × real time (machine time in the comments).

mod common;

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{ChildGuard, DAEMON_WAIT, Lines, WAIT, free_port};
use cyclomon::service::codec;
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Alarm, Status};
use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_cyclomon");

/// The daemon's configuration: loopback Zenoh on `port`, metrics on `metrics`, the state
/// in `state`, 16-revolution blocks (one a second at 8 Hz: the test learns hundreds of
/// blocks in seconds), and machine drive1 with `machine_extra` (learn or calibration).
fn write_config(path: &Path, port: u16, metrics: u16, state: &Path, machine_extra: &str) {
    let text = format!(
        "[zenoh]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n\
         [metrics]\nbind = \"127.0.0.1:{metrics}\"\n\
         [logging]\nlevel = \"info,zenoh=warn\"\n\
         [state]\ndir = \"{}\"\n\
         [analysis]\nrevs_per_block = 16\n\
         [machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\ntorque_nm = 20.0\n\
         {machine_extra}\n",
        state.display()
    );
    std::fs::write(path, text).expect("write config");
}

fn run_daemon(config: &Path) -> (ChildGuard, Lines) {
    let mut cmd = Command::new(BIN);
    cmd.args(["run", "--config"])
        .arg(config)
        .args(["--grace-s", "5"])
        .env_remove("RUST_LOG")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env_remove("STATE_DIRECTORY")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for (k, _) in std::env::vars() {
        if k.starts_with("CYCLOMON__") {
            cmd.env_remove(k);
        }
    }
    let mut child = cmd.spawn().expect("spawn cyclomon run");
    let lines = Lines::follow(child.stderr.take().expect("stderr"));
    let guard = ChildGuard(child);
    assert!(
        lines.shows_within("cyclomon is ready.", DAEMON_WAIT),
        "the daemon starts:\n{}",
        lines.text()
    );
    (guard, lines)
}

fn stop(mut daemon: ChildGuard, stderr: &Lines) {
    daemon.signal("TERM");
    let st = daemon
        .wait_for(Duration::from_secs(10))
        .unwrap_or_else(|| panic!("stops; stderr:\n{}", stderr.text()));
    assert_eq!(st.code(), Some(0), "{}", stderr.text());
}

/// `cyclomon simulate --publish` to drive1 at 8 Hz, 20 N·m, SNR 20 dB for `seconds` of
/// machine time at 50 × real time, run to its end (bounded).
fn publish(endpoint: &str, seconds: u32, seed: u64, fault: Option<&str>) {
    let mut args = vec![
        "simulate".to_string(),
        "--publish".into(),
        "--machine".into(),
        "drive1".into(),
    ];
    for a in [
        "--speed", "8", "--torque", "20", "--snr-db", "20", "--rate", "50",
    ] {
        args.push(a.into());
    }
    args.extend([
        "--seconds".into(),
        seconds.to_string(),
        "--seed".into(),
        seed.to_string(),
        "--connect".into(),
        endpoint.into(),
        "--connect-timeout-s".into(),
        "20".into(),
    ]);
    if let Some(f) = fault {
        args.extend(["--fault".into(), f.into()]);
    }
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, _, err) = client(&refs, Duration::from_secs(u64::from(seconds) / 50 + 60));
    assert_eq!(code, Some(0), "publish: {err}");
}

/// Runs a command to its end (bounded): exit code, stdout, stderr.
fn client(args: &[&str], limit: Duration) -> (Option<i32>, String, String) {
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
        .wait_for(limit)
        .unwrap_or_else(|| panic!("{args:?} ends; stderr:\n{}", err.text()));
    std::thread::sleep(Duration::from_millis(100));
    (st.code(), out.text(), err.text())
}

/// drive1's status over Zenoh (bounded).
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

/// Polls the status until `pred` holds (bounded by [`DAEMON_WAIT`]).
async fn status_where(
    s: &zenoh::Session,
    topics: &Topics,
    what: &str,
    pred: impl Fn(&Status) -> bool,
) -> Status {
    let mut last = None;
    let found = common::wait_until_async(DAEMON_WAIT, Duration::from_millis(200), async || {
        let st = status(s, topics).await?;
        if pred(&st) {
            return Some(st);
        }
        last = Some(st);
        None
    })
    .await;
    found.unwrap_or_else(|| panic!("status never showed {what}; last {last:#?}"))
}

/// The metrics page (a plain HTTP/1.0 GET on loopback, bounded).
fn metrics_page(port: u16) -> String {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).expect("connect metrics");
    s.set_read_timeout(Some(WAIT)).expect("timeout");
    s.write_all(b"GET /metrics HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n")
        .expect("request");
    let mut text = String::new();
    s.read_to_string(&mut text).expect("response");
    text
}

/// The value of the first sample line of `family` with `labels` (e.g. `machine="drive1"`).
fn metric(page: &str, family: &str, labels: &str) -> Option<f64> {
    page.lines()
        .filter(|l| l.starts_with(family) && l.contains(labels))
        .find_map(|l| l.rsplit(' ').next()?.parse().ok())
}

/// Every alarm put on drive1's alarm topic, as they come.
async fn alarm_subscriber(
    s: &zenoh::Session,
    topics: &Topics,
) -> zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>> {
    s.declare_subscriber(topics.alarm("drive1"))
        .await
        .expect("subscribe to the alarm topic")
}

/// Waits (bounded) for an alarm that satisfies `pred`.
async fn next_alarm(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    what: &str,
    pred: impl Fn(&Alarm) -> bool,
) -> Alarm {
    let mut seen = Vec::new();
    let deadline = tokio::time::Instant::now() + DAEMON_WAIT;
    loop {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, sub.recv_async()).await else {
            panic!("no alarm with {what}; seen {seen:#?}");
        };
        let a = codec::decode_alarm(&sample.encoding().to_string(), &sample.payload().to_bytes())
            .expect("an alarm");
        if pred(&a) {
            return a;
        }
        seen.push(a.display_line());
    }
}

fn commissioning(st: &Status) -> &cyclomon::service::proto::Commissioning {
    st.commissioning
        .as_ref()
        .unwrap_or_else(|| panic!("a commissioning in {st:#?}"))
}

/// A healthy recording of drive1's drive at 8 Hz, 20 N·m, SNR 20 dB (CSV).
fn recording(dir: &Path, name: &str, seconds: u32, seed: u64, fault: Option<&str>) -> PathBuf {
    let out = dir.join(name);
    let mut args = vec![
        "simulate".to_string(),
        "--speed".into(),
        "8".into(),
        "--torque".into(),
        "20".into(),
        "--snr-db".into(),
        "20".into(),
        "--seconds".into(),
        seconds.to_string(),
        "--seed".into(),
        seed.to_string(),
        "--quiet".into(),
        "--out".into(),
        out.display().to_string(),
    ];
    if let Some(f) = fault {
        args.extend(["--fault".into(), f.into()]);
    }
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, _, err) = client(&refs, WAIT);
    assert_eq!(code, Some(0), "simulate: {err}");
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_daemon_commissions_a_machine_across_a_restart_and_judges_against_what_it_learned() {
    let dir = tempfile::tempdir().expect("tempdir");
    let state = dir.path().join("state");
    let config = dir.path().join("cyclomon.toml");
    let port = free_port();
    let metrics = free_port();
    let endpoint = common::loopback(port);
    // 0.05 h = 180 s of machine time, 120 blocks in the 8 Hz bin.
    write_config(
        &config,
        port,
        metrics,
        &state,
        "learn = { hours = 0.05, min_blocks_per_bin = 120 }",
    );
    let topics = Topics::new("cyclomon");

    // 1. Learning: 60 s of healthy data, about 60 blocks.
    let (daemon, stderr) = run_daemon(&config);
    assert!(
        stderr.show("Commissioning begins"),
        "the start says it learns:\n{}",
        stderr.text()
    );
    let zc = common::open_client(&endpoint).await;
    publish(&endpoint, 60, 1, None);
    let st = status_where(&zc, &topics, "learning with blocks", |s| {
        s.commissioning
            .as_ref()
            .is_some_and(|c| c.state == "learning" && c.blocks >= 30)
    })
    .await;
    let c = commissioning(&st);
    assert_eq!(c.start, "new");
    assert!(c.progress_ratio > 0.0 && c.progress_ratio < 1.0, "{c:#?}");
    assert_eq!(c.bins.len(), 1, "{c:#?}");
    assert_eq!(c.bins[0].bin, "s8.0-t20.0");
    assert_eq!(c.bins[0].need, 120);
    // Nothing is judged while learning: no limits, no calibration, no condition alarm.
    assert!(st.calibration_id.is_empty(), "{st:#?}");
    assert!(
        st.indicators
            .iter()
            .all(|i| i.alert.is_nan() || i.alert <= 0.0),
        "{:#?}",
        st.indicators
    );
    let page = metrics_page(metrics);
    let ratio = metric(
        &page,
        "cyclomon_learning_progress_ratio",
        "machine=\"drive1\"",
    )
    .unwrap_or_else(|| panic!("the progress metric:\n{page}"));
    assert!(ratio > 0.0 && ratio < 1.0, "{ratio}");
    assert!(
        metric(&page, "cyclomon_learning_blocks", "bin=\"s8.0-t20.0\"").is_some_and(|n| n >= 30.0),
        "{page}"
    );
    let (code, text, err) = client(
        &["status", "--machine", "drive1", "--connect", &endpoint],
        WAIT,
    );
    assert_eq!(code, Some(0), "{err}");
    assert!(text.contains("commissioning learning:"), "{text}");
    assert!(text.contains("bin s8.0-t20.0"), "{text}");

    // 2. Stopped in the middle: the progress is kept and restored.
    common::close(&zc).await;
    stop(daemon, &stderr);
    let kept = c.blocks;
    assert!(state.join("drive1.learning").exists());
    let (daemon, stderr) = run_daemon(&config);
    assert!(
        stderr.show("Commissioning progress restored"),
        "{}",
        stderr.text()
    );
    let zc = common::open_client(&endpoint).await;
    let st = status_where(&zc, &topics, "the restored progress", |s| {
        s.commissioning
            .as_ref()
            .is_some_and(|c| c.start == "restored")
    })
    .await;
    let c = commissioning(&st);
    assert!(
        c.blocks >= kept,
        "{} blocks after the restart, {kept} before",
        c.blocks
    );
    assert_eq!(c.state, "learning");

    // 3. The rest: 200 s more; done at 180 s of data with ≥ 120 blocks.
    let alarms = alarm_subscriber(&zc, &topics).await;
    publish(&endpoint, 200, 2, None);
    let event = next_alarm(&alarms, "reason calibrated", |a| a.reason == "calibrated").await;
    assert_eq!(event.indicator, "machine");
    assert!(event.calibration_id.starts_with("drive1-"), "{event:#?}");
    assert!(
        stderr.shows_within("Commissioning finished: calibration learned", WAIT),
        "{}",
        stderr.text()
    );
    let st = status_where(&zc, &topics, "calibrated", |s| {
        s.commissioning
            .as_ref()
            .is_some_and(|c| c.state == "calibrated")
    })
    .await;
    let c = commissioning(&st);
    assert_eq!(c.calibration_id, event.calibration_id);
    let cal = state.join("drive1.cal.toml");
    assert_eq!(Path::new(&c.calibration_file), cal.as_path());
    assert!(
        !state.join("drive1.learning").exists(),
        "the progress goes once the calibration is written"
    );
    let page = metrics_page(metrics);
    assert_eq!(
        metric(
            &page,
            "cyclomon_learning_completed_total",
            "machine=\"drive1\""
        ),
        Some(1.0),
        "{page}"
    );
    assert_eq!(
        metric(
            &page,
            "cyclomon_learning_progress_ratio",
            "machine=\"drive1\""
        ),
        Some(1.0)
    );
    common::close(&zc).await;
    stop(daemon, &stderr);

    // 4. The learned file: `calibrate`'s format, sources online, data limits in the bin.
    let text = std::fs::read_to_string(&cal).expect("the learned file");
    let file: toml::Value = toml::from_str(&text).expect("TOML");
    assert_eq!(file["machine"].as_str(), Some("drive1"));
    assert_eq!(file["id"].as_str(), Some(event.calibration_id.as_str()));
    let sources = file["sources"].as_array().expect("sources");
    assert!(sources.len() >= 2, "one run per segment: {sources:#?}");
    assert!(
        sources
            .iter()
            .all(|s| s["name"].as_str().is_some_and(|n| n.starts_with("online "))),
        "{sources:#?}"
    );
    let bin = &file["bin"].as_array().expect("bins")[0];
    assert_eq!(bin["label"].as_str(), Some("s8.0-t20.0"));
    assert!(
        bin["blocks"].as_integer().is_some_and(|n| n >= 120),
        "{bin:#?}"
    );
    let data = bin["indicator"]
        .as_array()
        .expect("indicators")
        .iter()
        .filter(|i| i["source"].as_str() == Some("data"))
        .count();
    assert!(data >= 1, "limits from the data: {bin:#?}");
    // validate takes it as machines.drive1.calibration; analyze judges by it.
    let check = dir.path().join("check.toml");
    write_config(
        &check,
        free_port(),
        free_port(),
        &state,
        &format!("calibration = \"{}\"", cal.display()),
    );
    let (code, _, err) = client(&["validate", "--config", check.to_str().unwrap()], WAIT);
    assert_eq!(code, Some(0), "{err}");
    let healthy = recording(dir.path(), "healthy.csv", 30, 9, None);
    let (code, out, err) = client(
        &[
            "analyze",
            "--input",
            healthy.to_str().unwrap(),
            "--torque",
            "20",
            "--machine",
            "drive1",
            "--calibration",
            cal.to_str().unwrap(),
            "--json",
        ],
        WAIT,
    );
    assert_eq!(code, Some(0), "{err}");
    let json: Value = serde_json::from_str(&out).expect("JSON");
    assert!(
        json["calibration"]["id"]
            .as_str()
            .is_some_and(|id| id.starts_with(&event.calibration_id)),
        "{}",
        json["calibration"]
    );

    // 5. A third start uses the learned file and does not learn again; a housing-pin
    //    fault raises an alarm judged against it.
    let (daemon, stderr) = run_daemon(&config);
    assert!(
        stderr.show("Commissioning finished earlier"),
        "{}",
        stderr.text()
    );
    let zc = common::open_client(&endpoint).await;
    let alarms = alarm_subscriber(&zc, &topics).await;
    publish(&endpoint, 60, 3, Some("housing_pin:severity=40:onset=10"));
    let raised = next_alarm(&alarms, "a raised housing_pin alarm", |a| {
        matches!(a.level, 2 | 3) && a.suspects.iter().any(|s| s == "housing_pin")
    })
    .await;
    assert!(
        raised.calibration_id.starts_with(&event.calibration_id),
        "judged against the learned file: {raised:#?}"
    );
    let st = status_where(&zc, &topics, "calibrated at start", |s| {
        s.commissioning
            .as_ref()
            .is_some_and(|c| c.start == "calibrated")
    })
    .await;
    assert_eq!(commissioning(&st).state, "calibrated");
    common::close(&zc).await;
    stop(daemon, &stderr);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_with_a_bad_calibration_file_keeps_the_previous_calibration_and_says_so() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let state = d.join("state");
    let h1 = recording(d, "h1.csv", 60, 11, None);
    let cal = d.join("drive1-cal.toml");
    let (code, _, err) = client(
        &[
            "calibrate",
            "--input",
            h1.to_str().unwrap(),
            "--machine",
            "drive1",
            "--torque",
            "20",
            "--revs-per-block",
            "16",
            "--out",
            cal.to_str().unwrap(),
        ],
        DAEMON_WAIT,
    );
    assert_eq!(code, Some(0), "calibrate: {err}");
    let file: toml::Value = toml::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    let id = file["id"].as_str().expect("id").to_string();

    let config = d.join("cyclomon.toml");
    let port = free_port();
    let endpoint = common::loopback(port);
    write_config(
        &config,
        port,
        free_port(),
        &state,
        "calibration = \"drive1-cal.toml\"",
    );
    let (daemon, stderr) = run_daemon(&config);
    let topics = Topics::new("cyclomon");
    let zc = common::open_client(&endpoint).await;
    publish(&endpoint, 30, 12, None);
    let want = format!("{id}-s8.0-t20.0");
    status_where(&zc, &topics, "the file's calibration", |s| {
        s.calibration_id == want
    })
    .await;

    // A bad file under the same name: the reload is refused, the calibration stays.
    std::fs::write(&cal, "version = 1\nid = 3\n").expect("spoil the file");
    daemon.signal("HUP");
    assert!(
        stderr.shows_within("SIGHUP: new configuration refused", WAIT),
        "{}",
        stderr.text()
    );
    assert!(
        stderr.show("machines.drive1.calibration"),
        "{}",
        stderr.text()
    );
    let st = status_where(&zc, &topics, "the refused reload", |s| {
        !s.reload_refused.is_empty()
    })
    .await;
    assert!(
        st.reload_refused.contains("machines.drive1.calibration")
            && st.reload_refused.contains("not a calibration"),
        "{}",
        st.reload_refused
    );
    publish(&endpoint, 20, 13, None);
    let st = status_where(&zc, &topics, "blocks still judged by the file", |s| {
        s.calibration_id == want
            && s.indicators
                .iter()
                .all(|i| i.alert.is_finite() && i.alert > 0.0)
    })
    .await;
    assert!(!st.reload_refused.is_empty());
    let (code, text, err) = client(
        &["status", "--machine", "drive1", "--connect", &endpoint],
        WAIT,
    );
    assert_eq!(code, Some(0), "{err}");
    assert!(text.contains("reload refused"), "{text}");
    assert!(text.contains(&want), "{text}");
    common::close(&zc).await;
    stop(daemon, &stderr);
}
