//! Issue 13.6: a fleet on a real Zenoh network. Two `zenohd` routers connected to each other
//! (B connects to A), two daemons each owning its machine (`site-a` with drive1, a client
//! of router A; `site-b` with drive2, a client of router B), sensors and clients attached
//! to either router, each a separate process on free loopback ports:
//!
//! 1. both `cyclomon watch --json` (one through each router) see both daemons' tokens;
//! 2. the sensors of each machine publish through the *other* router (drive1's through B,
//!    drive2's through A), with a housing-pin fault: each daemon raises an alarm, and both
//!    watchers print both daemons' alarms, each believed (`"trust": "daemon"`, the instance
//!    that owns the machine);
//! 3. router B is killed: the watcher on A says daemon site-b has gone; drive1 (whose daemon
//!    is behind A) is still monitored: new sensor data through A is analysed (its status
//!    through A counts more blocks) and its daemon's alarm (an acknowledgement event)
//!    reaches the watcher on A.
//!
//! `zenohd` comes from `CYCLOMON_TEST_ZENOHD` (set by `scripts/test`); without it the test
//! fails and says so, like the other end-to-end tests. Every wait is bounded; every child is
//! killed and reaped when the test ends (the [`Children`] guard).

mod common;

use std::fs;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::Duration;

use common::{ChildGuard, DAEMON_WAIT, WAIT, free_port, http_get};
use serde_json::Value;

const CYCLOMON: &str = env!("CARGO_BIN_EXE_cyclomon");

fn zenohd() -> PathBuf {
    match std::env::var_os("CYCLOMON_TEST_ZENOHD").filter(|p| !p.is_empty()) {
        Some(p) if Path::new(&p).is_file() => PathBuf::from(p),
        Some(p) => panic!(
            "CYCLOMON_TEST_ZENOHD={} is not a file: run scripts/test, which installs zenohd",
            Path::new(&p).display()
        ),
        None => panic!("CYCLOMON_TEST_ZENOHD is not set: run scripts/test, which installs zenohd"),
    }
}

fn tail(path: &Path, n: usize) -> String {
    let text = fs::read(path).unwrap_or_default();
    let start = text.len().saturating_sub(n);
    String::from_utf8_lossy(&text[start..]).into_owned()
}

/// Every child process of the test, its output in files; all killed and reaped on drop,
/// the last started first.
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
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} ({cmd:?}): {e}"));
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
            tail(&self.err(name), 3000),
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

    /// Kills `name` now (SIGKILL: a router lost, not stopped).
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

/// A router on `port`, connecting to `peer_router` (if any): no scouting, no plugins.
fn start_router(ch: &mut Children, name: &str, port: u16, peer_router: Option<u16>) {
    let cfg = ch.dir.join(format!("{name}.json5"));
    let connect = peer_router.map_or(String::new(), |p| format!("\"tcp/127.0.0.1:{p}\""));
    fs::write(
        &cfg,
        format!(
            r#"{{
  mode: "router",
  listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},
  connect: {{ endpoints: [{connect}] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  plugins_loading: {{ enabled: false }},
}}
"#
        ),
    )
    .expect("write the router config");
    ch.spawn(
        name,
        Command::new(zenohd())
            .arg("-c")
            .arg(&cfg)
            .arg("--no-multicast-scouting")
            .env("RUST_LOG", "warn"),
    );
    ch.wait_for(name, "the router listens on its port", WAIT, |_| {
        TcpStream::connect(("127.0.0.1", port)).ok()
    });
}

/// A daemon `instance` owning `machine`, a client of the router on `router`.
fn start_daemon(ch: &mut Children, instance: &str, machine: &str, router: u16) -> u16 {
    let metrics = free_port();
    let path = ch.dir.join(format!("{instance}.toml"));
    fs::write(
        &path,
        format!(
            r#"[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{router}"]
listen = []
instance = "{instance}"

[metrics]
bind = "127.0.0.1:{metrics}"

[logging]
level = "info,zenoh=warn"

[machines.{machine}]
drive = "fca25g29"
accel_channels = ["a1"]
torque_nm = 20.0
"#
        ),
    )
    .expect("write the daemon config");
    ch.spawn(
        instance,
        Command::new(CYCLOMON)
            .args(["run", "--grace-s", "5", "--config"])
            .arg(&path)
            .env_remove("RUST_LOG"),
    );
    metrics
}

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

fn simulate(ch: &mut Children, name: &str, machine: &str, router: u16, seconds: &str) {
    ch.spawn(
        name,
        Command::new(CYCLOMON).args([
            "simulate",
            "--publish",
            "--machine",
            machine,
            "--connect",
            &endpoint(router),
            "--seconds",
            seconds,
            "--rate",
            "40",
            "--snr-db",
            "20",
            "--fault",
            "housing_pin:severity=40:onset=60",
        ]),
    );
}

/// The alarms `name` printed: its JSON lines.
fn alarms(ch: &Children, name: &str) -> Vec<Value> {
    ch.stdout(name)
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn raised_of<'a>(all: &'a [Value], machine: &str) -> Option<&'a Value> {
    all.iter()
        .find(|a| a["machine"] == machine && (a["level"] == "alert" || a["level"] == "danger"))
}

/// `blocks_processed` of `machine` as `cyclomon status` through `router` reports it.
fn blocks_of(machine: &str, router: u16) -> Option<u64> {
    let out = Command::new(CYCLOMON)
        .args(["status", "--json", "--machine", machine, "--timeout-s", "3"])
        .args(["--connect", &endpoint(router)])
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let v: Value = serde_json::from_str(text.lines().next()?).ok()?;
    v["blocks_processed"].as_u64()
}

#[test]
fn two_routers_two_daemons_alarms_reach_both_sides_and_a_lost_router_leaves_the_other_monitored() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let mut ch = Children {
        dir: tmp.path().to_path_buf(),
        procs: Vec::new(),
    };

    // 1. Two routers, B connected to A; a daemon behind each.
    let (pa, pb) = (free_port(), free_port());
    start_router(&mut ch, "router-a", pa, None);
    start_router(&mut ch, "router-b", pb, Some(pa));
    let ma = start_daemon(&mut ch, "site-a", "drive1", pa);
    let mb = start_daemon(&mut ch, "site-b", "drive2", pb);
    for (name, port) in [("site-a", ma), ("site-b", mb)] {
        ch.wait_for(
            name,
            "the daemon's /readyz answers 200",
            DAEMON_WAIT,
            |_| http_get(port, "/readyz").filter(|(s, _)| *s == 200),
        );
    }

    // A watcher on each router sees both daemons.
    for (name, port) in [("watch-a", pa), ("watch-b", pb)] {
        ch.spawn(
            name,
            Command::new(CYCLOMON).args(["watch", "--json", "--connect", &endpoint(port)]),
        );
    }
    for name in ["watch-a", "watch-b"] {
        for daemon in ["site-a", "site-b"] {
            let needle = format!("daemon {daemon} is alive");
            ch.wait_for(name, &format!("{name} sees {daemon}"), WAIT, |c| {
                c.stderr(name).contains(&needle).then_some(())
            });
        }
    }

    // 2. Each machine's sensors through the other router, with a fault: both daemons alarm,
    // and both watchers print both, each believed as the owning daemon's.
    simulate(&mut ch, "sensors-drive1", "drive1", pb, "160");
    simulate(&mut ch, "sensors-drive2", "drive2", pa, "160");
    for name in ["sensors-drive1", "sensors-drive2"] {
        let st = ch.wait_exit(name, Duration::from_secs(60));
        if !st.success() {
            ch.fail(name, &format!("the simulator exited with {st}"));
        }
    }
    for watcher in ["watch-a", "watch-b"] {
        for (machine, owner) in [("drive1", "site-a"), ("drive2", "site-b")] {
            let a = ch.wait_for(
                watcher,
                &format!("{watcher} prints a raised alarm of {machine}"),
                DAEMON_WAIT,
                |c| raised_of(&alarms(c, watcher), machine).cloned(),
            );
            assert_eq!(a["instance"], owner, "{watcher}: {a}");
            assert_eq!(a["trust"], "daemon", "{watcher}: {a}");
        }
    }

    // 3. Router B is lost. The watcher on A sees site-b go; drive1, whose daemon is behind
    // A, is still monitored through A.
    let before = blocks_of("drive1", pa).unwrap_or_else(|| {
        ch.fail(
            "site-a",
            "status of drive1 through router A before the loss",
        )
    });
    ch.kill("router-b");
    ch.wait_for(
        "watch-a",
        "the watcher on A says daemon site-b has gone",
        WAIT,
        |c| {
            c.stderr("watch-a")
                .contains("daemon site-b has gone")
                .then_some(())
        },
    );
    ch.check_running("site-a");
    simulate(&mut ch, "sensors-drive1-again", "drive1", pa, "40");
    let st = ch.wait_exit("sensors-drive1-again", Duration::from_secs(60));
    if !st.success() {
        ch.fail(
            "sensors-drive1-again",
            &format!("the simulator through A exited with {st}"),
        );
    }
    let after = ch.wait_for(
        "site-a",
        "drive1 analyses the new data through A",
        DAEMON_WAIT,
        |_| blocks_of("drive1", pa).filter(|&b| b > before),
    );
    assert!(after > before, "{before} → {after}");
    let ack = Command::new(CYCLOMON)
        .args(["ack", "--machine", "drive1", "--operator", "fleet-test"])
        .args(["--connect", &endpoint(pa)])
        .stdin(Stdio::null())
        .output()
        .expect("run cyclomon ack");
    assert!(
        ack.status.success(),
        "ack through A: {}",
        String::from_utf8_lossy(&ack.stderr)
    );
    let event = ch.wait_for(
        "watch-a",
        "the watcher on A prints drive1's acknowledgement event",
        WAIT,
        |c| {
            alarms(c, "watch-a")
                .into_iter()
                .find(|a| a["machine"] == "drive1" && a["operator"] == "fleet-test")
        },
    );
    assert_eq!(event["instance"], "site-a", "{event}");
    assert_eq!(event["trust"], "daemon", "{event}");
    // The daemon behind A kept running through the loss of B.
    ch.check_running("site-a");
}
