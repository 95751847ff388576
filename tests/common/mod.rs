//! Plumbing the integration tests share (`mod common;` in each file that needs it): free
//! loopback ports, child processes that are killed when a test ends, test Zenoh sessions
//! on loopback with multicast scouting off, a peer running the real ingest, and bounded
//! waits with one default, [`WAIT`].
//!
//! Every test binary compiles this module on its own and uses only part of it.

#![allow(dead_code)]

use std::io::Read;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use cyclomon::pipeline::SensorEvent;
use cyclomon::service::config::{Settings, ZenohSettings};
use cyclomon::service::ingest::{Ingest, MachineQueue};
use cyclomon::service::metrics::Metrics;
use cyclomon::service::session;

// ---------------------------------------------------------------------------------------
// Waits

/// The default bound of a wait for something that should happen: a message or a query
/// reply over loopback, a session connecting, a subscription propagating, a child process
/// starting, answering or ending. Each normally takes well under a second; 30 s leaves room
/// for a shared 2-core machine busy with other builds, and still fails a hang within half a
/// minute rather than at CI's time limit. A wait that needs longer names its own constant
/// and says why ([`DAEMON_WAIT`]); a wait that *is* the check (a grace time, a watchdog
/// period) and one that bounds a whole run of known length (a demo, a simulator feed) keep
/// their numbers where they are used.
pub const WAIT: Duration = Duration::from_secs(30);

/// The bound of a wait on the daemon's analysis of streamed data: a daemon start-up up to
/// ready (its first calibration included), a reload's new limits, an alarm raised by a
/// simulated fault. These run tens of blocks and a calibration job through the pipeline,
/// which takes far longer than a message when the machine is busy.
pub const DAEMON_WAIT: Duration = Duration::from_secs(60);

/// How long a test gives a Zenoh session to close at its end: closing is clean-up, so the
/// test neither fails nor hangs on it.
pub const CLOSE_WAIT: Duration = Duration::from_secs(2);

/// Calls `probe` until it gives a value, pausing `every` between calls, for at most
/// `limit`: the value, or `None` when the time is up. The probe runs at least once.
pub fn wait_until<T>(
    limit: Duration,
    every: Duration,
    mut probe: impl FnMut() -> Option<T>,
) -> Option<T> {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(v) = probe() {
            return Some(v);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(every);
    }
}

/// [`wait_until`] for async tests: the probe may await (a query, a put), and the whole wait,
/// a probe in flight included, ends at `limit`.
pub async fn wait_until_async<T>(
    limit: Duration,
    every: Duration,
    mut probe: impl AsyncFnMut() -> Option<T>,
) -> Option<T> {
    tokio::time::timeout(limit, async {
        loop {
            if let Some(v) = probe().await {
                return v;
            }
            tokio::time::sleep(every).await;
        }
    })
    .await
    .ok()
}

// ---------------------------------------------------------------------------------------
// Ports and child processes

/// A loopback TCP port that was free a moment ago (the OS picked it).
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a free loopback port");
    l.local_addr().expect("local address").port()
}

/// The Zenoh endpoint `tcp/127.0.0.1:{port}`.
pub fn loopback(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// The lines a child writes to a pipe, collected on a thread as they come.
#[derive(Clone, Default)]
pub struct Lines(Arc<std::sync::Mutex<Vec<String>>>);

impl Lines {
    pub fn follow(stream: impl Read + Send + 'static) -> Self {
        use std::io::BufRead;
        let lines = Self::default();
        let l = lines.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stream)
                .lines()
                .map_while(Result::ok)
            {
                l.0.lock().unwrap_or_else(|e| e.into_inner()).push(line);
            }
        });
        lines
    }

    /// Every line so far.
    pub fn lines(&self) -> Vec<String> {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    pub fn text(&self) -> String {
        self.lines().join("\n")
    }

    /// Whether `needle` shows within `limit`.
    pub fn shows_within(&self, needle: &str, limit: Duration) -> bool {
        wait_until(limit, Duration::from_millis(50), || {
            self.text().contains(needle).then_some(())
        })
        .is_some()
    }

    /// Whether `needle` shows within [`WAIT`].
    pub fn show(&self, needle: &str) -> bool {
        self.shows_within(needle, WAIT)
    }
}

/// A child process that is killed (and reaped) when the guard is dropped while it still
/// runs, so a test that fails or returns early leaves nothing behind.
pub struct ChildGuard(pub Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

impl ChildGuard {
    pub fn pid(&self) -> u32 {
        self.0.id()
    }

    /// Sends `sig` (e.g. `TERM`, `HUP`) with `kill(1)`.
    pub fn signal(&self, sig: &str) {
        let pid = self.pid().to_string();
        let st = Command::new("kill")
            .args([format!("-{sig}"), pid.clone()])
            .status()
            .expect("kill(1) runs");
        assert!(st.success(), "kill -{sig} {pid}");
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.0.try_wait(), Ok(None))
    }

    /// The exit status, if the child ends within `limit`.
    pub fn wait_for(&mut self, limit: Duration) -> Option<ExitStatus> {
        wait_until(limit, Duration::from_millis(20), || {
            self.0.try_wait().ok().flatten()
        })
    }

    /// The exit status and whatever the child wrote to its piped stdout and stderr, if it
    /// ends within `limit`; otherwise `None`, and the child is killed.
    pub fn output_within(mut self, limit: Duration) -> Option<Output> {
        fn drain(pipe: Option<impl Read + Send + 'static>) -> std::thread::JoinHandle<Vec<u8>> {
            std::thread::spawn(move || {
                let mut bytes = Vec::new();
                if let Some(mut p) = pipe {
                    let _ = p.read_to_end(&mut bytes);
                }
                bytes
            })
        }
        let stdout = drain(self.0.stdout.take());
        let stderr = drain(self.0.stderr.take());
        let status = self.wait_for(limit)?;
        Some(Output {
            status,
            stdout: stdout.join().unwrap_or_default(),
            stderr: stderr.join().unwrap_or_default(),
        })
    }

    /// [`Self::output_within`] on a blocking thread, for async tests (the runtime's threads
    /// stay free for the sessions the child talks to).
    pub async fn output_within_async(self, limit: Duration) -> Option<Output> {
        tokio::task::spawn_blocking(move || self.output_within(limit))
            .await
            .expect("join the waiting thread")
    }
}

/// `cyclomon ARGS` run to its end, bounded by [`WAIT`] (a panic, and the process killed,
/// past it): its exit status, stdout and stderr. Stdin is empty.
pub async fn cyclomon_output(args: &[&str]) -> Output {
    let child = Command::new(env!("CARGO_BIN_EXE_cyclomon"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn cyclomon");
    ChildGuard(child)
        .output_within_async(WAIT)
        .await
        .unwrap_or_else(|| panic!("cyclomon {args:?} did not end within {WAIT:?}"))
}

// ---------------------------------------------------------------------------------------
// The Python client

/// `deploy/clients/cyclomon_alarms.py`.
pub fn python_client() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("deploy/clients/cyclomon_alarms.py")
}

/// The Python with eclipse-zenoh (`scripts/test` sets CYCLOMON_TEST_PYTHON), else the
/// virtualenv `scripts/test` keeps in the user's cache.
pub fn zenoh_python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("CYCLOMON_TEST_PYTHON").filter(|p| !p.is_empty()) {
        return Some(PathBuf::from(p));
    }
    let cache = std::env::var_os("XDG_CACHE_HOME")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
    let venv = cache.join("cyclomon/venv/bin/python");
    venv.is_file().then_some(venv)
}

// ---------------------------------------------------------------------------------------
// Test Zenoh sessions

/// The Zenoh settings of a test peer that listens on `tcp/127.0.0.1:{port}` only: the
/// defaults otherwise (peer mode, no connect endpoint, multicast scouting off, see
/// `session::daemon_config`).
pub fn peer_settings(port: u16) -> ZenohSettings {
    let mut z = Settings::defaults().expect("defaults").zenoh;
    z.listen = vec![loopback(port)];
    z
}

/// Opens a daemon-side session on `z` (e.g. [`peer_settings`]).
pub async fn open_peer_on(z: &ZenohSettings) -> zenoh::Session {
    session::open(session::daemon_config(z).expect("peer config"))
        .await
        .expect("open the peer session")
}

/// A daemon-side peer listening on a free loopback port, and its endpoint.
pub async fn open_peer() -> (zenoh::Session, String) {
    let port = free_port();
    (open_peer_on(&peer_settings(port)).await, loopback(port))
}

/// A client session (`session::client_config`: peer mode, multicast scouting off, listening
/// nowhere) connecting to `endpoint`.
pub async fn open_client(endpoint: &str) -> zenoh::Session {
    session::open(session::client_config(Some(endpoint), None).expect("client config"))
        .await
        .expect("open the client session")
}

/// Closes a session at a test's end, waiting at most [`CLOSE_WAIT`], ignoring errors.
pub async fn close(s: &zenoh::Session) {
    let _ = tokio::time::timeout(CLOSE_WAIT, s.close()).await;
}

/// A daemon-side peer on a free loopback port running the real ingest of the default
/// settings' machine (`drive1`), as the daemon would.
pub struct IngestPeer {
    pub session: zenoh::Session,
    pub _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    pub queue: MachineQueue,
    pub metrics: Arc<Metrics>,
    pub endpoint: String,
}

/// An [`IngestPeer`] on the default settings with an ingest queue of 100 000 batches (a
/// whole test stream fits), after `adjust` (e.g. the machine's torque or angle source).
pub async fn ingest_peer(adjust: impl FnOnce(&mut Settings)) -> IngestPeer {
    let port = free_port();
    let mut s = Settings::defaults().expect("defaults");
    s.zenoh = peer_settings(port);
    s.queues.ingest = 100_000;
    adjust(&mut s);
    let metrics = Arc::new(Metrics::new().expect("metrics"));
    let (ingest, mut queues) = Ingest::new(&s, Arc::clone(&metrics));
    let session = open_peer_on(&s.zenoh).await;
    let subs = ingest.declare_subscribers(&session).await.expect("subs");
    IngestPeer {
        session,
        _subs: subs,
        queue: queues.remove(0),
        metrics,
        endpoint: loopback(port),
    }
}

/// The sum of `cyclomon_batches_rejected_total` over every label.
pub fn rejected_total(m: &Metrics) -> f64 {
    m.render()
        .lines()
        .filter(|l| l.starts_with("cyclomon_batches_rejected_total"))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

/// The next `n` events of the queue (bounded by [`WAIT`]); later ones stay queued.
pub async fn collect(q: &MachineQueue, n: usize) -> Vec<SensorEvent> {
    let mut got = Vec::new();
    let done = wait_until_async(WAIT, Duration::from_millis(5), async || {
        while got.len() < n {
            got.push(q.events.try_recv().ok()?);
        }
        Some(())
    })
    .await;
    assert!(
        done.is_some(),
        "{n} events within the timeout, got {}",
        got.len()
    );
    got
}

// ---------------------------------------------------------------------------------------
// A test session standing in for the daemon (issue 13.3: clients believe only the daemon)

/// Declares the daemon's liveliness token `{prefix}/@daemon/{instance}/{zid}` for `session`,
/// so that clients take what it sends for a daemon's.
pub async fn declare_daemon_token(
    session: &zenoh::Session,
    prefix: &str,
    instance: &str,
) -> zenoh::liveliness::LivelinessToken {
    let key = cyclomon::service::keys::Topics::new(prefix)
        .liveliness(instance, &session.zid().to_string());
    session
        .liveliness()
        .declare_token(key.as_str())
        .await
        .expect("declare the daemon's token")
}

/// `alarm` as the daemon on `session` sends it: naming `instance` and the session's id.
pub fn from_daemon(
    mut alarm: cyclomon::service::proto::Alarm,
    session: &zenoh::Session,
    instance: &str,
) -> cyclomon::service::proto::Alarm {
    alarm.instance = instance.to_string();
    alarm.daemon_zid = session.zid().to_string();
    alarm
}

/// `GET path` from a loopback HTTP server (the daemon's `/metrics`, Prometheus' API):
/// the status code and the body, or `None` when it cannot be had within 5 s.
pub fn http_get(port: u16, path: &str) -> Option<(u16, String)> {
    use std::io::Write;
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    s.set_write_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: 127.0.0.1:{port}\r\n\r\n").ok()?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).ok()?;
    let text = String::from_utf8_lossy(&buf).into_owned();
    let (head, body) = text.split_once("\r\n\r\n")?;
    let status = head.split_whitespace().nth(1)?.parse().ok()?;
    Some((status, body.to_string()))
}
