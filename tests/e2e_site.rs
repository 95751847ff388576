//! End-to-end test of a site with real parts, each a separate process: a `zenohd` router,
//! `cyclomon run` in client mode to it, a real Prometheus scraping the daemon every second,
//! two alarm subscribers that are clients of the router (the Python client
//! `deploy/clients/cyclomon_alarms.py` and `cyclomon watch --json`), and
//! `cyclomon simulate --publish` as the sensor side, with a housing-pin fault (severity 40,
//! onset at 90 s of machine time, SNR 20 dB, 240 s of machine time at 40 × real time).
//!
//! Checks: the simulator exits 0; both subscribers print the same first raised alarm (same
//! machine, indicator, level, alarm_sequence and calibration_id); Prometheus holds
//! `cyclomon_indicator_value` and `cyclomon_alarm_level` series of the machine, and the
//! housing-pin alarm level was 0 before the fault and ≥ 1 after it; the daemon stops on
//! SIGTERM with exit 0 within its grace time. A second test checks start errors: each one
//! a clear message and its documented exit code within seconds, never a hang.
//!
//! The outside tools come from the environment, set by `scripts/test`:
//! `CYCLOMON_TEST_ZENOHD`, `CYCLOMON_TEST_PROMETHEUS` and `CYCLOMON_TEST_PYTHON` (a Python
//! with eclipse-zenoh). A missing tool fails the test with a note to run `scripts/test`.
//!
//! Every child process is killed and reaped when the test ends (the [`Children`] guard);
//! every wait is bounded and fails with the tail of the child's stderr. Ports are free
//! loopback ports picked at run time; nothing listens beyond 127.0.0.1.

mod common;

use std::fs;
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use common::{ChildGuard, DAEMON_WAIT, WAIT, free_port, http_get};
use serde_json::Value;

const CYCLOMON: &str = env!("CARGO_BIN_EXE_cyclomon");

/// Machine time of the fault onset [s] and the simulator's speed-up over real time.
const ONSET_S: f64 = 90.0;
const RATE: f64 = 40.0;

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

fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .expect("clock after 1970")
        .as_secs_f64()
}

/// The last `n` bytes of a file, as text (for failure messages).
fn tail(path: &Path, n: usize) -> String {
    let text = fs::read(path).unwrap_or_default();
    let start = text.len().saturating_sub(n);
    String::from_utf8_lossy(&text[start..]).into_owned()
}

/// Every child process of a test, with its output files; all killed and reaped on drop,
/// the last started first.
struct Children {
    dir: PathBuf,
    procs: Vec<(String, ChildGuard)>,
}

impl Children {
    fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            procs: Vec::new(),
        }
    }

    fn stdout_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.out"))
    }

    fn stderr_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.err"))
    }

    /// Starts `cmd` as `name`, its stdout and stderr going to files in the test's directory.
    fn spawn(&mut self, name: &str, cmd: &mut Command) {
        let out = fs::File::create(self.stdout_path(name)).expect("stdout file");
        let err = fs::File::create(self.stderr_path(name)).expect("stderr file");
        let child = cmd
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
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

    /// Stdout of `name` so far, and its stderr tail.
    fn stdout(&self, name: &str) -> String {
        fs::read_to_string(self.stdout_path(name)).unwrap_or_default()
    }

    fn stderr_tail(&self, name: &str) -> String {
        tail(&self.stderr_path(name), 3000)
    }

    /// Panics with `what` and the child's stderr tail.
    fn fail(&self, name: &str, what: &str) -> ! {
        panic!(
            "{what}\n--- {name} stderr (tail) ---\n{}\n--- {name} stdout (tail) ---\n{}",
            self.stderr_tail(name),
            tail(&self.stdout_path(name), 2000)
        )
    }

    /// Panics if `name` has ended (with its status and stderr tail).
    fn check_running(&mut self, name: &str) {
        if let Ok(Some(st)) = self.child(name).0.try_wait() {
            self.fail(name, &format!("{name} ended early with {st}"));
        }
    }

    /// Waits up to `limit` for `name` to exit.
    fn wait_exit(&mut self, name: &str, limit: Duration) -> ExitStatus {
        let st = common::wait_until(limit, Duration::from_millis(50), || {
            match self.child(name).0.try_wait() {
                Ok(st) => st,
                Err(e) => self.fail(name, &format!("cannot wait for {name}: {e}")),
            }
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
}

impl Drop for Children {
    fn drop(&mut self) {
        // Each guard kills its child: the clients before the router they use.
        while self.procs.pop().is_some() {}
    }
}

/// Percent-encoding of a query-string value.
fn urlencode(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// A Prometheus API call: the `data.result` array, or the reason it failed.
fn prom_api(port: u16, path_and_query: &str) -> Result<Vec<Value>, String> {
    let (status, body) =
        http_get(port, path_and_query).ok_or_else(|| "no HTTP answer".to_string())?;
    let v: Value = serde_json::from_str(&body).map_err(|e| format!("{status}: {e}: {body}"))?;
    if status != 200 || v["status"] != "success" {
        return Err(format!("{status}: {body}"));
    }
    Ok(v["data"]["result"].as_array().cloned().unwrap_or_default())
}

fn prom_query(port: u16, q: &str, time: Option<f64>) -> Result<Vec<Value>, String> {
    let mut p = format!("/api/v1/query?query={}", urlencode(q));
    if let Some(t) = time {
        p.push_str(&format!("&time={t:.3}"));
    }
    prom_api(port, &p)
}

/// The (time, value) samples of a range query's only series.
fn prom_range(port: u16, q: &str, start: f64, end: f64) -> Result<Vec<(f64, f64)>, String> {
    let p = format!(
        "/api/v1/query_range?query={}&start={start:.3}&end={end:.3}&step=0.5",
        urlencode(q)
    );
    let result = prom_api(port, &p)?;
    let [series] = result.as_slice() else {
        return Err(format!("expected one series, got {result:?}"));
    };
    series["values"]
        .as_array()
        .ok_or_else(|| format!("no values in {series}"))?
        .iter()
        .map(|pair| {
            let t = pair[0].as_f64().ok_or("time")?;
            let v: f64 = pair[1]
                .as_str()
                .ok_or("value")?
                .parse()
                .map_err(|_| "value")?;
            Ok((t, v))
        })
        .collect::<Result<_, &str>>()
        .map_err(|e| format!("bad sample {e} in {series}"))
}

/// The first alarm line with level alert or danger in a subscriber's JSON-lines output.
fn first_raised(out: &str) -> Option<Value> {
    out.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .find(|a| a["level"] == "alert" || a["level"] == "danger")
}

fn write_daemon_config(dir: &Path, name: &str, zenoh_port: u16, metrics_port: u16) -> PathBuf {
    let path = dir.join(name);
    fs::write(
        &path,
        format!(
            r#"[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{zenoh_port}"]
listen = []

[metrics]
bind = "127.0.0.1:{metrics_port}"

[logging]
level = "info,zenoh=warn"

[machines.drive1]
drive = "fca25g29"
accel_channels = ["a1"]
torque_nm = 20.0
"#
        ),
    )
    .expect("write the daemon config");
    path
}

/// Starts `zenohd` on tcp/127.0.0.1:port: router, no multicast scouting, no plugins, no REST.
fn start_router(children: &mut Children, dir: &Path, port: u16) {
    let zenohd = tool("CYCLOMON_TEST_ZENOHD", "zenohd");
    let cfg = dir.join("zenohd.json5");
    fs::write(
        &cfg,
        format!(
            r#"{{
  mode: "router",
  listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},
  connect: {{ endpoints: [] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  plugins_loading: {{ enabled: false }},
}}
"#
        ),
    )
    .expect("write the router config");
    children.spawn(
        "zenohd",
        Command::new(zenohd)
            .arg("-c")
            .arg(&cfg)
            .arg("--no-multicast-scouting")
            .env("RUST_LOG", "warn"),
    );
    children.wait_for("zenohd", "zenohd listens on its port", WAIT, |_| {
        TcpStream::connect(("127.0.0.1", port)).ok()
    });
}

#[test]
fn a_fault_goes_from_the_simulator_through_a_router_to_both_clients_and_prometheus() {
    let prometheus = tool("CYCLOMON_TEST_PROMETHEUS", "prometheus");
    let python = tool("CYCLOMON_TEST_PYTHON", "a Python with eclipse-zenoh");
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let mut ch = Children::new(dir);

    // 1. The router.
    let zport = free_port();
    start_router(&mut ch, dir, zport);
    let endpoint = format!("tcp/127.0.0.1:{zport}");

    // 2. The daemon, a client of the router.
    let mport = free_port();
    let config = write_daemon_config(dir, "cyclomon.toml", zport, mport);
    ch.spawn(
        "daemon",
        Command::new(CYCLOMON)
            .args(["run", "--grace-s", "10", "--config"])
            .arg(&config)
            .env_remove("RUST_LOG")
            .env_remove("NOTIFY_SOCKET"),
    );
    ch.wait_for(
        "daemon",
        "the daemon's /readyz answers 200",
        DAEMON_WAIT,
        |_| http_get(mport, "/readyz").filter(|(s, _)| *s == 200),
    );

    // 3. Prometheus scraping it every second.
    let pport = free_port();
    let pcfg = dir.join("prometheus.yml");
    fs::write(
        &pcfg,
        format!(
            "global:\n  scrape_interval: 1s\n  evaluation_interval: 1s\n\
             scrape_configs:\n  - job_name: cyclomon\n    static_configs:\n      \
             - targets: [\"127.0.0.1:{mport}\"]\n"
        ),
    )
    .expect("write the Prometheus config");
    ch.spawn(
        "prometheus",
        Command::new(prometheus)
            .arg(format!("--config.file={}", pcfg.display()))
            .arg(format!(
                "--storage.tsdb.path={}",
                dir.join("tsdb").display()
            ))
            .arg(format!("--web.listen-address=127.0.0.1:{pport}"))
            .arg("--log.level=warn"),
    );
    ch.wait_for(
        "prometheus",
        "Prometheus /-/ready answers 200",
        WAIT,
        |_| http_get(pport, "/-/ready").filter(|(s, _)| *s == 200),
    );
    // The daemon is up in Prometheus' eyes before the data starts.
    ch.wait_for(
        "prometheus",
        "Prometheus scrapes the daemon (up == 1)",
        WAIT,
        |_| {
            prom_query(pport, "up{job=\"cyclomon\"} == 1", None)
                .ok()
                .filter(|r| !r.is_empty())
        },
    );

    // 4. Two alarm subscribers, clients of the router.
    ch.spawn(
        "python",
        Command::new(&python)
            .arg(common::python_client())
            .args([
                "--connect",
                &endpoint,
                "--machine",
                "drive1",
                "--format",
                "json",
            ])
            .env("PYTHONUNBUFFERED", "1"),
    );
    ch.spawn(
        "watch",
        Command::new(CYCLOMON).args([
            "watch",
            "--json",
            "--machine",
            "drive1",
            "--connect",
            &endpoint,
        ]),
    );
    ch.wait_for("python", "the Python client subscribes", WAIT, |c| {
        c.stderr_tail("python")
            .contains("listening on")
            .then_some(())
    });
    ch.wait_for("watch", "cyclomon watch subscribes", WAIT, |c| {
        c.stderr_tail("watch")
            .contains("subscribed to")
            .then_some(())
    });
    // Subscriptions reach the router's routing table asynchronously.
    std::thread::sleep(Duration::from_millis(500));

    // 5. The sensors: a housing-pin fault at 90 s of machine time.
    let sim_start = now_s();
    ch.spawn(
        "simulate",
        Command::new(CYCLOMON).args([
            "simulate",
            "--publish",
            "--machine",
            "drive1",
            "--connect",
            &endpoint,
            "--seconds",
            "240",
            "--rate",
            "40",
            "--snr-db",
            "20",
            "--fault",
            "housing_pin:severity=40:onset=90",
        ]),
    );
    let onset_wall = sim_start + ONSET_S / RATE;

    // 6. Checks.
    let st = ch.wait_exit("simulate", Duration::from_secs(45));
    if !st.success() {
        ch.fail("simulate", &format!("the simulator exited with {st}"));
    }
    let py = ch.wait_for(
        "python",
        "the Python client prints a raised alarm",
        WAIT,
        |c| first_raised(&c.stdout("python")),
    );
    let wa = ch.wait_for("watch", "cyclomon watch prints a raised alarm", WAIT, |c| {
        first_raised(&c.stdout("watch"))
    });
    for key in [
        "machine",
        "indicator",
        "level",
        "alarm_sequence",
        "calibration_id",
    ] {
        assert_eq!(
            py[key], wa[key],
            "the two subscribers disagree on {key}:\npython: {py}\nwatch:  {wa}"
        );
    }
    assert_eq!(py["machine"], "drive1", "{py}");
    assert!(
        py["alarm_sequence"].as_u64().is_some(),
        "alarm_sequence is a number: {py}"
    );

    // Prometheus: the series exist, and the housing-pin level rose from 0 to ≥ 1.
    ch.check_running("daemon");
    let hp = "cyclomon_alarm_level{machine=\"drive1\",indicator=\"housing_pin\"}";
    let samples = ch.wait_for(
        "prometheus",
        "Prometheus has scraped the housing-pin alarm level ≥ 1",
        WAIT,
        |_| {
            prom_range(pport, hp, sim_start - 5.0, now_s())
                .ok()
                .filter(|s| s.iter().any(|&(_, v)| v >= 1.0))
        },
    );
    for q in [
        "cyclomon_indicator_value{machine=\"drive1\"}",
        "cyclomon_alarm_level{machine=\"drive1\"}",
    ] {
        let r = prom_query(pport, q, None)
            .unwrap_or_else(|e| ch.fail("prometheus", &format!("query {q}: {e}")));
        assert!(!r.is_empty(), "Prometheus has no series for {q}");
    }
    // Level 0 before the fault: every sample scraped before the onset (in wall time:
    // the simulator's start + 90 s / 40) is 0, and the series began at 0 before it rose. On
    // a loaded machine the first analysed block can land after the onset's wall time, so
    // a sample before the onset is not required, only a 0 before the rise.
    let rise = samples
        .iter()
        .position(|&(_, v)| v >= 1.0)
        .expect("a sample ≥ 1 (waited for above)");
    assert!(
        rise > 0 && samples[..rise].iter().all(|&(_, v)| v == 0.0),
        "the housing-pin level did not start at 0 before it rose: {samples:?}"
    );
    assert!(
        samples
            .iter()
            .filter(|&&(t, _)| t <= onset_wall)
            .all(|&(_, v)| v == 0.0),
        "the housing-pin level was not 0 before the fault onset (wall {onset_wall:.3}): {samples:?}"
    );
    let at_onset = prom_query(pport, &format!("max_over_time({hp}[1m])"), Some(onset_wall))
        .unwrap_or_else(|e| ch.fail("prometheus", &format!("query at the onset: {e}")));
    if let Some(v) = at_onset.first().and_then(|s| s["value"][1].as_str()) {
        assert_eq!(
            v, "0",
            "max level up to the onset (time={onset_wall:.3}) is {v}, expected 0"
        );
    }
    let q = format!("max_over_time({hp}[5m])");
    let r = prom_query(pport, &q, None)
        .unwrap_or_else(|e| ch.fail("prometheus", &format!("query {q}: {e}")));
    let max: f64 = r
        .first()
        .and_then(|s| s["value"][1].as_str())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{q}: no value in {r:?}"));
    assert!(max >= 1.0, "{q} = {max}, expected ≥ 1");

    // SIGTERM: the daemon stops with exit 0 within its grace time (10 s).
    ch.child("daemon").signal("TERM");
    let st = ch.wait_exit("daemon", Duration::from_secs(12));
    if st.code() != Some(0) {
        ch.fail(
            "daemon",
            &format!("the daemon exited with {st} after SIGTERM"),
        );
    }
}

/// Runs `cyclomon run --config FILE` and expects it to exit within `limit`: (code, stderr).
fn run_expecting_exit(
    dir: &Path,
    name: &str,
    config: &Path,
    limit: Duration,
) -> (Option<i32>, String) {
    let mut ch = Children::new(dir);
    ch.spawn(
        name,
        Command::new(CYCLOMON)
            .args(["run", "--config"])
            .arg(config)
            .env_remove("RUST_LOG")
            .env_remove("NOTIFY_SOCKET"),
    );
    let st = ch.wait_exit(name, limit);
    (
        st.code(),
        fs::read_to_string(ch.stderr_path(name)).unwrap_or_default(),
    )
}

#[test]
fn start_errors_exit_at_once_with_a_clear_message() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let limit = Duration::from_secs(15);

    // The metrics port is taken.
    let held = TcpListener::bind("127.0.0.1:0").expect("bind");
    let taken = held.local_addr().expect("addr").port();
    let mut ch = Children::new(dir);
    let zport = free_port();
    start_router(&mut ch, dir, zport);
    let cfg = write_daemon_config(dir, "port-taken.toml", zport, taken);
    let (code, err) = run_expecting_exit(dir, "port-taken", &cfg, limit);
    assert!(matches!(code, Some(c) if c != 0), "exit {code:?}: {err}");
    assert!(
        err.contains("metrics.bind") && err.contains(&taken.to_string()),
        "the message names metrics.bind and the address: {err}"
    );
    drop(ch);
    drop(held);

    // Client mode, no router listening.
    let cfg = write_daemon_config(dir, "no-router.toml", free_port(), free_port());
    let (code, err) = run_expecting_exit(dir, "no-router", &cfg, limit);
    assert_eq!(code, Some(1), "exit code: {err}");
    assert!(
        err.contains("Zenoh session"),
        "the message names the session: {err}"
    );

    // A drive file that does not exist.
    let cfg = write_daemon_config(dir, "missing-drive.toml", free_port(), free_port());
    let text = fs::read_to_string(&cfg)
        .expect("read")
        .replace("drive = \"fca25g29\"", "drive = \"missing.toml\"");
    fs::write(&cfg, text).expect("write");
    let (code, err) = run_expecting_exit(dir, "missing-drive", &cfg, limit);
    assert_eq!(code, Some(64), "exit code: {err}");
    assert!(
        err.contains("machines.drive1.drive") && err.contains("missing.toml"),
        "the message names the key and the file: {err}"
    );
}
