//! Issue 13.5, nothing lost across router outages. Real parts, each a separate process on
//! free loopback ports: a `zenohd` router; `cyclomon run` as a peer that listens on its own
//! port and connects to the router, with a state directory; the sensors of drive1
//! (`cyclomon simulate --publish`, one run after another, faulty then healthy, so alarms are
//! raised and cleared all the time) and the operators' acknowledgements (`cyclomon ack`, each
//! an alarm record) straight into the daemon's port, so alarms go on being made while the
//! router is away; and two alarm subscribers that are clients of the router only:
//! `cyclomon watch --json` from the start, and the Python client
//! (`deploy/clients/cyclomon_alarms.py`) from after the first outage (a late joiner).
//!
//! The router is killed (SIGKILL) and started again on its port [`OUTAGES`] times; during
//! each outage the faulty drive goes on and two acknowledgements are made. At the end,
//! every `alarm_sequence` of the daemon's history (`cyclomon history --json`, asked of the
//! daemon directly) was printed exactly once and in order by each subscriber, alarms made
//! during the outages among them, and neither said it missed one (exit 0 on SIGINT/SIGTERM).
//!
//! `zenohd` comes from `CYCLOMON_TEST_ZENOHD`, Python from `CYCLOMON_TEST_PYTHON` (both set by
//! `scripts/test`). Every wait is bounded; every child is killed and reaped when the test
//! ends.

mod common;

use std::fs;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use common::{ChildGuard, DAEMON_WAIT, WAIT, free_port, loopback};
use serde_json::Value;

const CYCLOMON: &str = env!("CARGO_BIN_EXE_cyclomon");

/// How many times the router goes away and comes back.
const OUTAGES: usize = 3;

/// How long each outage lasts: long enough for the faulty drive to change some levels and
/// for the acknowledgements to be made.
const OUTAGE: Duration = Duration::from_secs(3);

fn tool(var: &str, what: &str) -> PathBuf {
    match std::env::var_os(var).filter(|p| !p.is_empty()) {
        Some(p) if Path::new(&p).is_file() => PathBuf::from(p),
        Some(p) => panic!(
            "{var}={} is not a file: run scripts/test, which installs {what}",
            Path::new(&p).display()
        ),
        None => panic!("{var} is not set: run scripts/test, which installs {what}"),
    }
}

fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

fn tail(path: &Path, n: usize) -> String {
    let text = fs::read(path).unwrap_or_default();
    let start = text.len().saturating_sub(n);
    String::from_utf8_lossy(&text[start..]).into_owned()
}

/// The test's child processes, their output in files; all killed and reaped on drop.
struct Children {
    dir: PathBuf,
    procs: Vec<(String, ChildGuard)>,
}

impl Children {
    fn out(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.out"))
    }

    fn err(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.err"))
    }

    fn spawn(&mut self, name: &str, cmd: &mut Command) {
        let out = fs::File::create(self.out(name)).expect("stdout file");
        let err = fs::File::create(self.err(name)).expect("stderr file");
        let child = cmd
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .env_remove("STATE_DIRECTORY")
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} ({cmd:?}): {e}"));
        // A name used again (the router's restarts) replaces the old, ended child.
        self.procs.retain(|(n, _)| n != name);
        self.procs.push((name.to_string(), ChildGuard(child)));
    }

    fn child(&mut self, name: &str) -> &mut ChildGuard {
        &mut self
            .procs
            .iter_mut()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("no child named {name}"))
            .1
    }

    fn stdout(&self, name: &str) -> String {
        fs::read_to_string(self.out(name)).unwrap_or_default()
    }

    fn stderr(&self, name: &str) -> String {
        fs::read_to_string(self.err(name)).unwrap_or_default()
    }

    fn fail(&self, name: &str, what: &str) -> ! {
        panic!(
            "{what}\n--- {name} stderr (tail) ---\n{}\n--- {name} stdout (tail) ---\n{}",
            tail(&self.err(name), 4000),
            tail(&self.out(name), 2000)
        )
    }

    fn check_running(&mut self, name: &str) {
        if let Ok(Some(st)) = self.child(name).0.try_wait() {
            self.fail(name, &format!("{name} ended early with {st}"));
        }
    }

    fn wait_exit(&mut self, name: &str, limit: Duration) -> ExitStatus {
        let st = common::wait_until(limit, Duration::from_millis(50), || {
            self.child(name).0.try_wait().ok().flatten()
        });
        st.unwrap_or_else(|| self.fail(name, &format!("{name} did not exit within {limit:?}")))
    }

    /// Polls `probe` every 100 ms for up to `limit` while `name` runs.
    fn wait_for<T>(
        &mut self,
        name: &str,
        what: &str,
        limit: Duration,
        mut probe: impl FnMut(&Self) -> Option<T>,
    ) -> T {
        let got = common::wait_until(limit, Duration::from_millis(100), || {
            let v = probe(self);
            if v.is_none() {
                self.check_running(name);
            }
            v
        });
        got.unwrap_or_else(|| self.fail(name, &format!("{what}: not within {limit:?}")))
    }

    fn kill(&mut self, name: &str) {
        let c = self.child(name);
        let _ = c.0.kill();
        let _ = c.0.wait();
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        while self.procs.pop().is_some() {}
    }
}

/// The router on `port`: no scouting, no plugins.
fn start_router(ch: &mut Children, port: u16) {
    let cfg = ch.dir.join("router.json5");
    fs::write(
        &cfg,
        format!(
            r#"{{
  mode: "router",
  listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  plugins_loading: {{ enabled: false }},
}}
"#
        ),
    )
    .expect("write the router config");
    ch.spawn(
        "router",
        Command::new(tool("CYCLOMON_TEST_ZENOHD", "zenohd"))
            .arg("-c")
            .arg(&cfg)
            .arg("--no-multicast-scouting")
            .env("RUST_LOG", "warn"),
    );
    ch.wait_for("router", "the router listens on its port", WAIT, |_| {
        TcpStream::connect(("127.0.0.1", port)).ok()
    });
}

/// The alarm records of a subscriber's JSON lines, in the order printed.
fn printed(ch: &Children, name: &str) -> Vec<Value> {
    ch.stdout(name)
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|v| v["machine"] == "drive1")
        .collect()
}

fn sequences(alarms: &[Value]) -> Vec<u64> {
    alarms
        .iter()
        .filter_map(|a| a["alarm_sequence"].as_u64())
        .collect()
}

/// `cyclomon ARGS`, bounded by [`WAIT`]: (success, stdout, stderr).
fn cyclomon(args: &[&str]) -> (bool, String, String) {
    let child = Command::new(CYCLOMON)
        .args(args)
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn cyclomon");
    let out = ChildGuard(child)
        .output_within(WAIT)
        .unwrap_or_else(|| panic!("cyclomon {args:?} did not end within {WAIT:?}"));
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The daemon's history of drive1, asked of the daemon directly.
fn history(daemon: &str) -> Vec<Value> {
    let (ok, out, err) = cyclomon(&[
        "history",
        "--machine",
        "drive1",
        "--json",
        "--connect",
        daemon,
    ]);
    assert!(ok, "cyclomon history: {err}");
    out.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect()
}

/// Sensor runs of drive1 into the daemon's own port, one after another until `stop`: a
/// housing-pin fault from the start (levels rise), then a healthy drive (they fall again).
/// The children are killed when the thread ends.
fn feed(daemon: String, dir: PathBuf, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u32> {
    std::thread::spawn(move || {
        let mut runs = 0;
        while !stop.load(Ordering::Relaxed) {
            // Faulty runs, then healthy ones (no fault at all).
            let fault: &[&str] = if runs % 2 == 0 {
                &["--fault", "housing_pin:severity=40:onset=0"]
            } else {
                &[]
            };
            let log = fs::File::create(dir.join(format!("sensors-{runs}.err"))).expect("log");
            let child = Command::new(CYCLOMON)
                .args(["simulate", "--publish", "--machine", "drive1"])
                .args(["--speed", "4", "--torque", "20", "--snr-db", "20"])
                .args(["--seconds", "120", "--rate", "40"])
                .args(fault)
                .args(["--connect", &daemon, "--connect-timeout-s", "10"])
                .env_remove("RUST_LOG")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(log)
                .spawn()
                .expect("spawn cyclomon simulate");
            let mut guard = ChildGuard(child);
            while guard.is_running() && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(50));
            }
            runs += 1;
        }
        runs
    })
}

/// Stops the sensor feed when the test ends, however it ends.
struct StopFeed(Arc<AtomicBool>);

impl Drop for StopFeed {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

#[test]
fn alarms_made_while_the_router_is_down_reach_every_subscriber_once_and_in_order() {
    let python = tool("CYCLOMON_TEST_PYTHON", "a Python with eclipse-zenoh");
    let tmp = tempfile::tempdir().expect("temp dir");
    let mut ch = Children {
        dir: tmp.path().to_path_buf(),
        procs: Vec::new(),
    };
    let (router_port, daemon_port, metrics) = (free_port(), free_port(), free_port());
    let (router, daemon) = (loopback(router_port), loopback(daemon_port));
    start_router(&mut ch, router_port);

    // The daemon: a peer of its own port and of the router; its history holds every alarm.
    let config = tmp.path().join("cyclomon.toml");
    fs::write(
        &config,
        format!(
            r#"[zenoh]
listen = ["{daemon}"]
connect = ["{router}"]
instance = "outage"

[metrics]
bind = "127.0.0.1:{metrics}"

[logging]
level = "info,zenoh=warn"

[alarms]
history_len = 100000

[publish]
alarm_cache = 100000

[state]
dir = "{}"
"#,
            tmp.path().join("state").display()
        ),
    )
    .expect("write the daemon config");
    ch.spawn(
        "daemon",
        Command::new(CYCLOMON)
            .args(["run", "--grace-s", "5", "--config"])
            .arg(&config)
            .env_remove("RUST_LOG"),
    );
    ch.wait_for("daemon", "the daemon is ready", DAEMON_WAIT, |c| {
        c.stderr("daemon")
            .contains("cyclomon is ready.")
            .then_some(())
    });

    // `cyclomon watch`, a client of the router only.
    let client = tmp.path().join("client.json5");
    fs::write(
        &client,
        format!(
            r#"{{ mode: "client", connect: {{ endpoints: ["{router}"] }},
  scouting: {{ multicast: {{ enabled: false }} }} }}
"#
        ),
    )
    .expect("write the client config");
    ch.spawn(
        "watch",
        Command::new(CYCLOMON)
            .args(["watch", "--json", "--zenoh-config"])
            .arg(&client)
            .env_remove("RUST_LOG"),
    );
    ch.wait_for("watch", "watch sees the daemon", WAIT, |c| {
        c.stderr("watch")
            .contains("daemon outage is alive")
            .then_some(())
    });

    // The faulty drive, straight into the daemon.
    let stop = Arc::new(AtomicBool::new(false));
    let _stop_feed = StopFeed(Arc::clone(&stop));
    let feeder = feed(daemon.clone(), tmp.path().to_path_buf(), Arc::clone(&stop));
    ch.wait_for("watch", "watch prints a raised alarm", DAEMON_WAIT, |c| {
        printed(c, "watch")
            .iter()
            .any(|a| a["level"] == "alert" || a["level"] == "danger")
            .then_some(())
    });

    // The outages.
    let mut windows = Vec::new();
    for round in 0..OUTAGES {
        ch.kill("router");
        let down = now_ns();
        for k in 0..2 {
            let operator = format!("outage-{round}-{k}");
            let (ok, _, err) = cyclomon(&[
                "ack",
                "--machine",
                "drive1",
                "--operator",
                &operator,
                "--connect",
                &daemon,
            ]);
            assert!(ok, "ack {operator} straight to the daemon: {err}");
        }
        let left = OUTAGE.saturating_sub(Duration::from_nanos((now_ns() - down) as u64));
        std::thread::sleep(left);
        ch.check_running("daemon");
        start_router(&mut ch, router_port);
        windows.push((down, now_ns()));
        // Both acknowledgements of this outage reach the watcher once the router is back.
        let wanted = format!("outage-{round}-1");
        ch.wait_for(
            "watch",
            &format!("watch prints the acknowledgement made in outage {round}"),
            WAIT,
            |c| {
                printed(c, "watch")
                    .iter()
                    .any(|a| a["operator"] == wanted.as_str())
                    .then_some(())
            },
        );
        if round == 0 {
            // The Python client joins late: after alarms it never saw were made.
            ch.spawn(
                "python",
                Command::new(&python)
                    .arg(common::python_client())
                    .args(["--connect", &router])
                    .env_remove("RUST_LOG"),
            );
        }
        // The drive goes on with the router up for a while.
        std::thread::sleep(Duration::from_secs(2));
    }

    // The drive stops; what the daemon made is in its history.
    stop.store(true, Ordering::Relaxed);
    let runs = feeder.join().expect("the feeder thread");
    assert!(
        runs >= 2,
        "the sensors ran faulty and healthy: {runs} run(s)"
    );
    std::thread::sleep(Duration::from_secs(1));
    let hist = history(&daemon);
    let want = sequences(&hist);
    assert_eq!(
        want,
        (1..=want.len() as u64).collect::<Vec<_>>(),
        "the daemon's history is numbered without a gap"
    );
    let during: Vec<u64> = hist
        .iter()
        .filter(|a| {
            let t = a["time_ns"].as_i64().unwrap_or(0);
            windows.iter().any(|&(d, u)| t >= d && t <= u)
        })
        .filter_map(|a| a["alarm_sequence"].as_u64())
        .collect();
    assert!(
        during.len() >= 2 * OUTAGES,
        "alarms made while the router was down: {during:?} (windows {windows:?})"
    );
    let levels: Vec<&str> = hist.iter().filter_map(|a| a["level"].as_str()).collect();
    assert!(
        levels.contains(&"ok") && (levels.contains(&"alert") || levels.contains(&"danger")),
        "the faulty drive raised and cleared alarms: {levels:?}"
    );

    // Each subscriber printed every one of them once, in order, and missed nothing.
    let last = *want.last().expect("the history has alarms");
    for name in ["watch", "python"] {
        ch.wait_for(name, &format!("{name} prints alarm #{last}"), WAIT, |c| {
            sequences(&printed(c, name)).contains(&last).then_some(())
        });
    }
    ch.child("watch").signal("INT");
    ch.child("python").signal("TERM");
    for name in ["watch", "python"] {
        let st = ch.wait_exit(name, WAIT);
        let got = sequences(&printed(&ch, name));
        if got != want {
            let missing: Vec<_> = want.iter().filter(|s| !got.contains(s)).collect();
            ch.fail(
                name,
                &format!(
                    "{name} printed {} alarms, the daemon made {}: missing {missing:?}; printed {got:?}",
                    got.len(),
                    want.len()
                ),
            );
        }
        if !st.success() || ch.stderr(name).contains("MISSED") {
            ch.fail(
                name,
                &format!("{name} ended with {st}, or said it missed alarms"),
            );
        }
        for a in printed(&ch, name) {
            assert_eq!(a["trust"], "daemon", "{name}: {a}");
        }
    }
    ch.child("daemon").signal("TERM");
    let st = ch.wait_exit("daemon", Duration::from_secs(15));
    assert!(st.success(), "the daemon's exit after SIGTERM: {st}");
}
