//! Issue 13.4, nothing lost across restarts: `cyclomon run` with a state directory, fed a
//! faulty drive by `cyclomon simulate --publish` with latching on, is killed with SIGKILL
//! while alarms (raised levels, then a flood of acknowledgements, each an alarm record)
//! are being made, and started again: the history goes on without a gap or a duplicate
//! in `alarm_sequence`, every alarm a client saw before the kill is still there with the
//! same content, no sequence number ever names two different alarms on the alarm key,
//! the raised levels stay latched through healthy data until an operator acknowledges,
//! and the status says what was restored. A SIGTERM restart then keeps it all too and
//! publishes nothing a second time. A state file that is cut short is set aside and
//! reported, and the daemon starts clean.
//!
//! Every process is a child killed by its guard, every wait is bounded, every port a free
//! loopback port; signals are sent with `kill(1)`.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{ChildGuard, DAEMON_WAIT, Lines, free_port};
use cyclomon::service::codec::{self, protobuf_encoding};
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Acknowledgement, Alarm, Level, Status, names};
use prost::Message;

const BIN: &str = env!("CARGO_BIN_EXE_cyclomon");

fn write_config(path: &Path, port: u16, state: &Path) {
    let metrics = free_port();
    let text = format!(
        "[zenoh]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n\
         [metrics]\nbind = \"127.0.0.1:{metrics}\"\n\
         [logging]\nlevel = \"info,zenoh=warn\"\n\
         [alarms]\nlatching = true\nhistory_len = 100000\n\
         [state]\ndir = \"{}\"\n",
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
        "{}",
        lines.text()
    );
    (guard, lines)
}

/// `cyclomon simulate --publish` for drive1 into `endpoint`, at 50 × real time.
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

/// A client session on the daemon's endpoint that keeps every alarm put on drive1's key.
struct Client {
    session: zenoh::Session,
    topics: Topics,
    seen: Arc<Mutex<Vec<Alarm>>>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl Client {
    async fn open(endpoint: &str) -> Self {
        let session = common::open_client(endpoint).await;
        let topics = Topics::new("cyclomon");
        let seen = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&seen);
        let sub = session
            .declare_subscriber(topics.alarm("drive1"))
            .callback(move |s| {
                if let Ok(a) =
                    codec::decode_alarm(&s.encoding().to_string(), &s.payload().to_bytes())
                {
                    sink.lock().unwrap().push(a);
                }
            })
            .await
            .expect("subscribe to the alarms");
        Self {
            session,
            topics,
            seen,
            _sub: sub,
        }
    }

    async fn status(&self) -> Option<Status> {
        let replies = self
            .session
            .get(self.topics.status("drive1"))
            .timeout(Duration::from_secs(3))
            .await
            .ok()?;
        let reply = tokio::time::timeout(Duration::from_secs(5), replies.recv_async())
            .await
            .ok()?
            .ok()?;
        let s = reply.result().ok()?;
        codec::decode_status(&s.encoding().to_string(), &s.payload().to_bytes()).ok()
    }

    async fn history(&self) -> Option<Vec<Alarm>> {
        let replies = self
            .session
            .get(self.topics.alarm_history("drive1"))
            .timeout(Duration::from_secs(3))
            .await
            .ok()?;
        let reply = tokio::time::timeout(Duration::from_secs(5), replies.recv_async())
            .await
            .ok()?
            .ok()?;
        let s = reply.result().ok()?;
        codec::decode_history(&s.encoding().to_string(), &s.payload().to_bytes())
            .ok()
            .map(|h| h.alarms)
    }

    /// An acknowledgement put (fire and forget) of every latched indicator.
    async fn ack(&self, operator: &str) {
        let ack = Acknowledgement {
            machine: "drive1".into(),
            operator: operator.into(),
            ..Default::default()
        };
        let _ = self
            .session
            .put(self.topics.alarm_ack("drive1"), ack.encode_to_vec())
            .encoding(protobuf_encoding(names::ACKNOWLEDGEMENT))
            .await;
    }

    fn seen(&self) -> Vec<Alarm> {
        self.seen.lock().unwrap().clone()
    }

    async fn close(self) {
        common::close(&self.session).await;
    }
}

/// What tells two alarm records apart (values may be NaN, which is never equal).
type Key = (u64, String, i32, i32, i64, String, Vec<String>);

fn key(a: &Alarm) -> Key {
    (
        a.alarm_sequence,
        a.indicator.clone(),
        a.level,
        a.previous_level,
        a.time_ns,
        a.operator.clone(),
        a.cleared.clone(),
    )
}

fn keys(h: &[Alarm]) -> Vec<Key> {
    h.iter().map(key).collect()
}

/// Each indicator's last announced level in a history.
fn last_levels(h: &[Alarm]) -> Vec<(String, i32)> {
    let mut out: Vec<(String, i32)> = Vec::new();
    for a in h.iter().filter(|a| a.indicator != "machine") {
        match out.iter_mut().find(|(n, _)| *n == a.indicator) {
            Some(e) => e.1 = a.level,
            None => out.push((a.indicator.clone(), a.level)),
        }
    }
    out
}

fn raised(a: &Alarm) -> bool {
    a.indicator != "machine" && matches!(Level::try_from(a.level), Ok(Level::Alert | Level::Danger))
}

/// The history's sequence numbers are 1, 2, …, n: no gap, no duplicate.
fn assert_gapless(h: &[Alarm], daemon: &Lines) {
    for (k, a) in h.iter().enumerate() {
        assert_eq!(
            a.alarm_sequence,
            k as u64 + 1,
            "history[{k}] breaks the sequence: {:?}\ndaemon:\n{}",
            h.iter().map(|a| a.alarm_sequence).collect::<Vec<_>>(),
            daemon.text()
        );
    }
}

/// Every alarm seen on the alarm key is the history's alarm of that number.
fn assert_same_alarms(wire: &[Alarm], h: &[Alarm]) {
    for a in wire {
        let Some(k) = (a.alarm_sequence as usize).checked_sub(1) else {
            panic!("alarm_sequence 0 on the wire: {a:?}");
        };
        if let Some(b) = h.get(k) {
            assert_eq!(
                key(a),
                key(b),
                "sequence {} names two different alarms",
                a.alarm_sequence
            );
        }
    }
}

async fn wait_for<T>(what: &str, mut f: impl AsyncFnMut() -> Option<T>) -> T {
    common::wait_until_async(DAEMON_WAIT, Duration::from_millis(250), async || f().await)
        .await
        .unwrap_or_else(|| panic!("{what} within {DAEMON_WAIT:?}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_while_alarms_are_raised_loses_nothing_and_sigterm_neither() {
    let dir = tempfile::tempdir().expect("tempdir");
    let state = dir.path().join("state");
    let config = dir.path().join("cyclomon.toml");
    let port = free_port();
    let ep = common::loopback(port);
    write_config(&config, port, &state);

    // --- Run 1: a faulty drive, latching on; SIGKILL amid a flood of alarm records.
    let (mut daemon, err1) = run_daemon(&config);
    assert!(err1.show("No state file yet"), "{}", err1.text());
    let client = Client::open(&ep).await;
    let feed = simulate(&ep, 600, Some("housing_pin:severity=40:onset=20"));
    let first = wait_for("a raised alarm in the history", async || {
        let h = client.history().await?;
        h.iter().any(raised).then_some(h)
    })
    .await;
    let flood_until = Instant::now() + Duration::from_millis(1500);
    let kill_at = Instant::now() + Duration::from_millis(700);
    let mut before_kill = first.clone();
    let mut killed = false;
    while Instant::now() < flood_until {
        client.ack("flood").await;
        if !killed && Instant::now() >= kill_at {
            // What a client saw last before the kill must survive it.
            if let Some(h) = client.history().await {
                before_kill = h;
            }
            daemon.signal("KILL");
            killed = true;
        }
        tokio::time::sleep(Duration::from_millis(3)).await;
    }
    assert!(
        daemon.wait_for(Duration::from_secs(5)).is_some(),
        "SIGKILL ends it"
    );
    drop(feed);
    let wire1 = client.seen();
    client.close().await;
    assert!(
        before_kill.len() > first.len(),
        "acknowledgements made records before the kill"
    );

    // --- Run 2: everything goes on from the file.
    let (mut daemon, err2) = run_daemon(&config);
    assert!(err2.show("State restored"), "{}", err2.text());
    let client = Client::open(&ep).await;
    let h2 = client.history().await.expect("history after SIGKILL");
    assert_gapless(&h2, &err2);
    assert!(
        h2.len() >= before_kill.len(),
        "{} alarms before the kill, {} after",
        before_kill.len(),
        h2.len()
    );
    assert_eq!(keys(&h2[..before_kill.len()]), keys(&before_kill));
    assert_same_alarms(&wire1, &h2);
    let st = client.status().await.expect("status");
    let info = st.state.clone().expect("status.state");
    assert_eq!(info.start, "restored", "{info:?}");
    assert_eq!(info.restored_alarms, h2.len() as u64);
    assert_eq!(info.restored_sequence, h2.len() as u64);
    assert!(info.file.ends_with("drive1.state"), "{info:?}");
    let levels = last_levels(&h2);
    // The history holds component alarms (issue 11): a component's level is the highest
    // held level of its family indicators (`comb_<name>`, `env_<name>`) in the status.
    for (name, level) in &levels {
        let family: Vec<_> = st
            .indicators
            .iter()
            .filter(|i| {
                i.indicator == format!("comb_{name}") || i.indicator == format!("env_{name}")
            })
            .collect();
        assert!(
            !family.is_empty(),
            "{name}'s indicators in the status {st:?}"
        );
        let held = family
            .iter()
            .map(|i| i.held_level)
            .max()
            .unwrap_or_default();
        assert_eq!(held, *level, "{name} before the kill and after: {family:?}");
    }
    let raised_names: Vec<String> = levels
        .iter()
        .filter(|(_, l)| matches!(Level::try_from(*l), Ok(Level::Alert | Level::Danger)))
        .map(|(n, _)| n.clone())
        .collect();
    assert!(!raised_names.is_empty(), "{levels:?}");
    // Healthy data: the live levels fall, the announced ones stay latched.
    let _feed = simulate(&ep, 600, None);
    let latched = wait_for("latched indicators on healthy data", async || {
        let st = client.status().await?;
        let l: Vec<String> = st
            .indicators
            .iter()
            .filter(|i| i.latched)
            .map(|i| i.indicator.clone())
            .collect();
        (!l.is_empty()).then_some(l)
    })
    .await;
    // The alarm topic and history carry component alarms (issue 11): the latched
    // indicators are the evidence of the raised components, which stay raised with them.
    let st = client.status().await.expect("status");
    assert!(
        raised_names
            .iter()
            .all(|n| st.raised_components.contains(n)),
        "latched {latched:?}: components {:?} ⊉ {raised_names:?}",
        st.raised_components
    );
    // The operator acknowledges: the latches fall, numbered on from the file.
    let before_ack = client.history().await.expect("history").len();
    let out = Command::new(BIN)
        .args(["ack", "--machine", "drive1", "--operator", "restart-test"])
        .args(["--connect", &ep, "--timeout-s", "10"])
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .output()
        .expect("cyclomon ack");
    assert!(out.status.success(), "{out:?}");
    let h3 = wait_for("the acknowledgement in the history", async || {
        let h = client.history().await?;
        h.iter()
            .skip(before_ack)
            .any(|a| a.operator == "restart-test" && !a.cleared.is_empty())
            .then_some(h)
    })
    .await;
    assert_gapless(&h3, &err2);
    let st = client.status().await.expect("status");
    assert!(st.indicators.iter().all(|i| !i.latched), "{st:?}");

    // --- SIGTERM and run 3: the same history, nothing latched, nothing published again.
    let wire2_before = client.seen().len();
    daemon.signal("TERM");
    assert!(
        daemon.wait_for(Duration::from_secs(10)).is_some(),
        "{}",
        err2.text()
    );
    let wire2 = client.seen();
    assert!(wire2.len() >= wire2_before);
    client.close().await;
    let (mut daemon, err3) = run_daemon(&config);
    let client = Client::open(&ep).await;
    let h4 = client.history().await.expect("history after SIGTERM");
    assert_gapless(&h4, &err3);
    assert!(h4.len() >= h3.len());
    assert_eq!(keys(&h4[..h3.len()]), keys(&h3));
    assert_same_alarms(&wire2, &h4);
    let st = client.status().await.expect("status");
    let info = st.state.clone().expect("status.state");
    assert_eq!(
        (info.start.as_str(), info.republished),
        ("restored", 0),
        "a clean stop had every alarm put: {info:?}"
    );
    assert!(st.indicators.iter().all(|i| !i.latched), "{st:?}");
    // `cyclomon history --json` reads the same history.
    let out = Command::new(BIN)
        .args(["history", "--machine", "drive1", "--json", "--connect", &ep])
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .output()
        .expect("cyclomon history");
    assert!(out.status.success(), "{out:?}");
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| !l.trim().is_empty())
        .count();
    assert_eq!(lines, h4.len());
    client.close().await;
    daemon.signal("TERM");
    assert!(daemon.wait_for(Duration::from_secs(10)).is_some());
}

#[test]
fn a_truncated_state_file_is_set_aside_reported_and_the_machine_starts_clean() {
    let dir = tempfile::tempdir().expect("tempdir");
    let state = dir.path().join("state");
    std::fs::create_dir_all(&state).expect("state dir");
    let file = state.join("drive1.state");
    std::fs::write(
        &file,
        "{\"format\":\"cyclomon-state\",\"version\":1,\"length\":900,\"fnv1a64\":\"0\"}\n{\"machine\":\"dri",
    )
    .expect("write a cut file");
    let config = dir.path().join("cyclomon.toml");
    let port = free_port();
    write_config(&config, port, &state);
    let (mut daemon, err) = run_daemon(&config);
    assert!(err.show("set aside"), "{}", err.text());
    assert!(err.show("truncated"), "{}", err.text());
    let aside: Vec<String> = std::fs::read_dir(&state)
        .expect("list")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("drive1.state.corrupt-"))
        .collect();
    assert_eq!(aside.len(), 1, "{aside:?}");
    // The daemon wrote a fresh file at once.
    let fresh = std::fs::read_to_string(&file).expect("a fresh state file");
    assert!(
        fresh.starts_with("{\"format\":\"cyclomon-state\""),
        "{fresh}"
    );
    daemon.signal("TERM");
    assert!(daemon.wait_for(Duration::from_secs(10)).is_some());
}
