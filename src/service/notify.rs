//! systemd service notification (`sd_notify(3)`) and a watchdog fed by pipeline progress.
//!
//! The unit runs the daemon with `Type=notify`, `NotifyAccess=main` and `WatchdogSec=`
//! (`deploy/systemd/cyclomon.service`). systemd passes three environment variables:
//!
//! * `NOTIFY_SOCKET`: an absolute path, or `@name` for a socket in the Linux abstract
//!   namespace. Each notification is one datagram of newline-separated `KEY=value` lines
//!   sent to it ([`Notifier`]). Unset (not run by systemd): every call is `Ok` and sends
//!   nothing, so the daemon needs no special case when started by hand.
//! * `WATCHDOG_USEC`: the watchdog period in µs; the usual ping period is half of it
//!   ([`Notifier::watchdog_interval`]).
//! * `WATCHDOG_PID`: the process the watchdog is meant for. When it names another process
//!   (we inherited the environment from a parent), the watchdog does not apply to us and
//!   [`Notifier::watchdog`] sends nothing.
//!
//! Unlike `sd_notify(3)` with `unset_environment`, nothing here unsets the variables: the
//! daemon is multi-threaded and `std::env::remove_var` is unsafe there. The variables are
//! read once ([`Notifier::from_env`]); the parsing itself is the pure
//! [`Notifier::from_values`], which the tests drive.
//!
//! **Sending never blocks**: the socket is non-blocking, so a call from an async task cannot
//! stall the runtime; a full queue at systemd comes back as a [`NotifyError::Send`]
//! (`WouldBlock`) that the caller logs and that the next tick repeats. A datagram is kept
//! under systemd's 4096-byte limit for one notification (`STATUS=` is cut at a character
//! boundary).
//!
//! **Reload** ([`Notifier::reloading`]) sends `RELOADING=1` with `MONOTONIC_USEC=` (the
//! `CLOCK_MONOTONIC` time in µs) as systemd ≥ 253 expects for `Type=notify-reload`; with
//! plain `Type=notify` the extra field is ignored. After a reload the daemon sends
//! [`Notifier::ready`] again.
//!
//! **Watchdog fed by progress** ([`WatchdogFeed`]): every worker thread registers a
//! [`Heartbeat`] and calls [`Heartbeat::beat`] from its loop — after each block and also on
//! its receive-timeout tick, so a worker that is idle because no data arrive keeps beating
//! and only a wedged worker goes silent. Every [`Notifier::watchdog_interval`] the daemon
//! calls [`Notifier::feed_watchdog`]: `WATCHDOG=1` only when no worker has been silent for
//! longer than `max_silence`, otherwise a `STATUS=` line naming the silent workers and no
//! ping, so systemd restarts the daemon after `WatchdogSec`. A heartbeat that is dropped
//! without [`Heartbeat::retire`] (a worker that panicked or returned by mistake) stays
//! registered and goes silent: a dead worker is caught like a wedged one.
//!
//! Conventions: durations as [`Duration`], instants as [`std::time::Instant`] (monotonic);
//! heartbeats are stored as whole milliseconds since the feed's epoch, so a silence is
//! measured to ±1 ms.

use std::ffi::OsStr;
use std::fmt;
use std::io;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::error::{Classify, ExitCode};

/// Largest datagram systemd accepts as one notification (its `NOTIFY_BUFFER_MAX`, `PIPE_BUF`).
pub const MAX_DATAGRAM: usize = 4096;

/// Why a notification could not be set up or sent. Every variant names the socket or the
/// variable; all are runtime failures (exit 1).
#[derive(Debug, thiserror::Error)]
pub enum NotifyError {
    /// `NOTIFY_SOCKET` is not a socket address we can use.
    #[error(
        "NOTIFY_SOCKET={value:?}: {reason} (expected an absolute path or @name for an abstract socket)"
    )]
    BadSocket { value: String, reason: String },
    /// `WATCHDOG_USEC` or `WATCHDOG_PID` is not a valid number.
    #[error("{var}={value:?}: {allowed}")]
    BadVariable {
        var: &'static str,
        value: String,
        allowed: &'static str,
    },
    /// The local datagram socket could not be created.
    #[error("cannot create a datagram socket for the notification socket {socket}: {source}")]
    Socket {
        socket: String,
        #[source]
        source: io::Error,
    },
    /// Sending a notification failed (no such socket, refused, queue full, …).
    #[error("cannot send {what} to the notification socket {socket}: {source}")]
    Send {
        socket: String,
        what: String,
        #[source]
        source: io::Error,
    },
}

impl Classify for NotifyError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::Runtime
    }
}

/// Where notifications go: the address and an unbound datagram socket to send from.
#[derive(Debug)]
struct Target {
    socket: UnixDatagram,
    addr: SocketAddr,
    /// The address as the user wrote it (a path or `@name`), for messages.
    name: String,
}

/// Sends `sd_notify` messages to systemd; a no-op when not run under systemd.
///
/// `Send + Sync`: share one behind an `Arc` between the tasks that report.
#[derive(Debug)]
pub struct Notifier {
    target: Option<Target>,
    /// `WATCHDOG_USEC`, when the watchdog applies to this process.
    watchdog: Option<Duration>,
    /// `WATCHDOG_PID` is unset or names this process.
    watchdog_is_ours: bool,
}

impl Notifier {
    /// A notifier that sends nothing (every call `Ok`).
    pub fn disabled() -> Self {
        Self {
            target: None,
            watchdog: None,
            watchdog_is_ours: false,
        }
    }

    /// From the environment: `NOTIFY_SOCKET`, `WATCHDOG_USEC`, `WATCHDOG_PID` and our pid.
    /// Leaves the environment as it is.
    pub fn from_env() -> Result<Self, NotifyError> {
        let socket = std::env::var_os("NOTIFY_SOCKET");
        let usec = std::env::var_os("WATCHDOG_USEC");
        let pid = std::env::var_os("WATCHDOG_PID");
        Self::from_values(
            socket.as_deref(),
            usec.as_deref(),
            pid.as_deref(),
            std::process::id(),
        )
    }

    /// From given values of `NOTIFY_SOCKET`, `WATCHDOG_USEC`, `WATCHDOG_PID` and our pid.
    ///
    /// * No (or an empty) `NOTIFY_SOCKET`: a [`disabled`](Self::disabled) notifier; the
    ///   watchdog variables are then not looked at.
    /// * `NOTIFY_SOCKET` must start with `/` (a path) or `@` (an abstract name, Linux).
    /// * `WATCHDOG_USEC`: an integer 1 ≤ µs < 2⁶⁴−1 (systemd's "infinity" is refused like 0).
    /// * `WATCHDOG_PID`: a pid ≥ 1; another pid than `my_pid` disables the watchdog.
    pub fn from_values(
        notify_socket: Option<&OsStr>,
        watchdog_usec: Option<&OsStr>,
        watchdog_pid: Option<&OsStr>,
        my_pid: u32,
    ) -> Result<Self, NotifyError> {
        let Some(raw) = notify_socket.filter(|s| !s.is_empty()) else {
            return Ok(Self::disabled());
        };
        let (addr, name) = parse_socket(raw)?;
        let watchdog_is_ours = match watchdog_pid {
            None => true,
            Some(v) => {
                parse_number(
                    v,
                    "WATCHDOG_PID",
                    "expected a process id, 1 ≤ value ≤ 2147483647",
                    1,
                    2_147_483_647,
                )? == u64::from(my_pid)
            }
        };
        let watchdog = match watchdog_usec {
            Some(v) if watchdog_is_ours => Some(Duration::from_micros(parse_number(
                v,
                "WATCHDOG_USEC",
                "expected microseconds, 1 ≤ value < 18446744073709551615",
                1,
                u64::MAX - 1,
            )?)),
            _ => None,
        };
        let socket = UnixDatagram::unbound()
            .and_then(|s| s.set_nonblocking(true).map(|()| s))
            .map_err(|source| NotifyError::Socket {
                socket: name.clone(),
                source,
            })?;
        Ok(Self {
            target: Some(Target { socket, addr, name }),
            watchdog,
            watchdog_is_ours,
        })
    }

    /// Whether notifications are sent at all (`NOTIFY_SOCKET` was set).
    pub fn is_enabled(&self) -> bool {
        self.target.is_some()
    }

    /// The notification socket as given (a path or `@name`), if any.
    pub fn socket_name(&self) -> Option<&str> {
        self.target.as_ref().map(|t| t.name.as_str())
    }

    /// The watchdog period `WATCHDOG_USEC`, when the watchdog applies to this process.
    pub fn watchdog_timeout(&self) -> Option<Duration> {
        self.watchdog
    }

    /// How often to ping: half of `WATCHDOG_USEC`, or `None` when there is no watchdog
    /// for this process.
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog.map(|t| t / 2)
    }

    /// `READY=1`: start-up (or a reload) is complete.
    pub fn ready(&self) -> Result<(), NotifyError> {
        self.send("READY=1")
    }

    /// `RELOADING=1` with `MONOTONIC_USEC=` (for `Type=notify-reload`); send
    /// [`ready`](Self::ready) when the reload is done.
    pub fn reloading(&self) -> Result<(), NotifyError> {
        match monotonic_usec() {
            Some(us) => self.send(&format!("RELOADING=1\nMONOTONIC_USEC={us}")),
            None => self.send("RELOADING=1"),
        }
    }

    /// `STOPPING=1`: the daemon began to shut down.
    pub fn stopping(&self) -> Result<(), NotifyError> {
        self.send("STOPPING=1")
    }

    /// `STATUS=…`: one line for `systemctl status`. Control characters (newlines included)
    /// become spaces and the text is cut to fit one datagram.
    pub fn status(&self, text: &str) -> Result<(), NotifyError> {
        self.send(&status_message(text))
    }

    /// `WATCHDOG=1`, only when the watchdog applies to this process (see
    /// [`watchdog_interval`](Self::watchdog_interval)); otherwise nothing is sent.
    pub fn watchdog(&self) -> Result<(), NotifyError> {
        if self.watchdog.is_none() {
            return Ok(());
        }
        self.send("WATCHDOG=1")
    }

    /// `WATCHDOG=trigger`: ask systemd to act as if the watchdog had expired. Sent unless
    /// `WATCHDOG_PID` names another process (it works without `WatchdogSec=` too).
    pub fn watchdog_trigger(&self) -> Result<(), NotifyError> {
        if !self.watchdog_is_ours {
            return Ok(());
        }
        self.send("WATCHDOG=trigger")
    }

    /// `EXTEND_TIMEOUT_USEC=…`: ask for `extra` more time for the start, reload or stop in
    /// progress (e.g. a long first calibration before `READY=1`).
    pub fn extend_timeout(&self, extra: Duration) -> Result<(), NotifyError> {
        let us = u64::try_from(extra.as_micros()).unwrap_or(u64::MAX - 1);
        self.send(&format!("EXTEND_TIMEOUT_USEC={us}"))
    }

    /// `ERRNO=…`: the error number the daemon fails with (shown by `systemctl status`).
    pub fn errno(&self, errno: i32) -> Result<(), NotifyError> {
        self.send(&format!("ERRNO={errno}"))
    }

    /// The watchdog rule of the daemon: `WATCHDOG=1` when every worker of `feed` beat
    /// within `max_silence` of `now`; otherwise no ping and a `STATUS=` line naming the
    /// silent workers ([`silent_status`]). Returns what was decided.
    pub fn feed_watchdog(
        &self,
        feed: &WatchdogFeed,
        now: Instant,
        max_silence: Duration,
    ) -> Result<WatchdogOutcome, NotifyError> {
        match feed.healthy(now, max_silence) {
            Ok(()) => {
                self.watchdog()?;
                Ok(WatchdogOutcome::Fed)
            }
            Err(silent) => {
                self.status(&silent_status(&silent, max_silence))?;
                Ok(WatchdogOutcome::Withheld(silent))
            }
        }
    }

    /// Sends one datagram (no-op without a socket).
    fn send(&self, message: &str) -> Result<(), NotifyError> {
        let Some(t) = &self.target else {
            return Ok(());
        };
        t.socket
            .send_to_addr(message.as_bytes(), &t.addr)
            .map_err(|source| NotifyError::Send {
                socket: t.name.clone(),
                what: first_key(message).to_owned(),
                source,
            })?;
        Ok(())
    }
}

/// What [`Notifier::feed_watchdog`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WatchdogOutcome {
    /// Every worker was alive: `WATCHDOG=1` was sent (when the watchdog applies).
    Fed,
    /// These workers were silent: no ping, a `STATUS=` line instead.
    Withheld(Vec<String>),
}

/// The `STATUS=` text for silent workers, e.g.
/// `watchdog withheld: no progress for more than 15 s from worker(s) press3`.
pub fn silent_status(silent: &[String], max_silence: Duration) -> String {
    format!(
        "watchdog withheld: no progress for more than {} s from worker(s) {}",
        max_silence.as_secs_f64(),
        silent.join(", ")
    )
}

/// `/path` → a path address, `@name` → an abstract address; the name is kept for messages.
fn parse_socket(raw: &OsStr) -> Result<(SocketAddr, String), NotifyError> {
    let bytes = raw.as_bytes();
    let name = raw.to_string_lossy().into_owned();
    let bad = |reason: String| NotifyError::BadSocket {
        value: name.clone(),
        reason,
    };
    let addr = match bytes.first() {
        Some(b'/') => SocketAddr::from_pathname(Path::new(raw))
            .map_err(|e| bad(format!("not a usable socket path ({e})")))?,
        Some(b'@') if bytes.len() > 1 => abstract_addr(&bytes[1..]).map_err(bad)?,
        Some(b'@') => return Err(bad("an abstract name needs at least one character".into())),
        _ => return Err(bad("neither an absolute path nor an abstract name".into())),
    };
    Ok((addr, name))
}

#[cfg(any(target_os = "linux", target_os = "android"))]
fn abstract_addr(name: &[u8]) -> Result<SocketAddr, String> {
    #[cfg(target_os = "android")]
    use std::os::android::net::SocketAddrExt;
    #[cfg(target_os = "linux")]
    use std::os::linux::net::SocketAddrExt;
    SocketAddr::from_abstract_name(name).map_err(|e| format!("not a usable abstract name ({e})"))
}

#[cfg(not(any(target_os = "linux", target_os = "android")))]
fn abstract_addr(_name: &[u8]) -> Result<SocketAddr, String> {
    Err("abstract socket names exist on Linux only".into())
}

/// A decimal integer in `min..=max` (surrounding blanks are not accepted, like systemd).
fn parse_number(
    raw: &OsStr,
    var: &'static str,
    allowed: &'static str,
    min: u64,
    max: u64,
) -> Result<u64, NotifyError> {
    let err = || NotifyError::BadVariable {
        var,
        value: raw.to_string_lossy().into_owned(),
        allowed,
    };
    let text = raw.to_str().ok_or_else(err)?;
    match text.parse::<u64>() {
        Ok(n) if (min..=max).contains(&n) => Ok(n),
        _ => Err(err()),
    }
}

/// `STATUS=` plus the text on one line, cut to fit [`MAX_DATAGRAM`].
fn status_message(text: &str) -> String {
    const KEY: &str = "STATUS=";
    let mut out = String::with_capacity(KEY.len() + text.len().min(MAX_DATAGRAM));
    out.push_str(KEY);
    for c in text.chars() {
        let c = if c.is_control() { ' ' } else { c };
        if out.len() + c.len_utf8() > MAX_DATAGRAM {
            break;
        }
        out.push(c);
    }
    out
}

/// The key of a message's first line, for error messages (`STATUS`, `READY`, …).
fn first_key(message: &str) -> &str {
    message.split(['=', '\n']).next().unwrap_or(message)
}

/// `CLOCK_MONOTONIC` in µs, the clock systemd compares `MONOTONIC_USEC=` with.
///
/// `std::time::Instant` reads the same clock but does not expose its value, and the
/// crate has no `libc` dependency, so this declares `clock_gettime(2)` itself. Only on
/// 64-bit Linux, where `struct timespec` is two 64-bit integers on every ABI.
#[cfg(all(target_os = "linux", target_pointer_width = "64"))]
fn monotonic_usec() -> Option<u64> {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clock_id: i32, tp: *mut Timespec) -> i32;
    }
    const CLOCK_MONOTONIC: i32 = 1;
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable `struct timespec` of the 64-bit Linux ABI and
    // CLOCK_MONOTONIC is always supported; the call writes only into `ts`.
    let rc = unsafe { clock_gettime(CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return None;
    }
    let sec = u64::try_from(ts.tv_sec).ok()?;
    let usec = u64::try_from(ts.tv_nsec).ok()? / 1_000;
    sec.checked_mul(1_000_000)?.checked_add(usec)
}

/// Elsewhere the value is unknown and `RELOADING=1` goes without `MONOTONIC_USEC=`.
#[cfg(not(all(target_os = "linux", target_pointer_width = "64")))]
fn monotonic_usec() -> Option<u64> {
    None
}

/// One registered worker: its name and its last beat.
#[derive(Debug)]
struct Slot {
    name: String,
    /// Milliseconds since the feed's epoch of the latest beat (registration counts as one).
    last_ms: AtomicU64,
    /// Beats so far (registration not counted).
    beats: AtomicU64,
}

#[derive(Debug)]
struct FeedInner {
    epoch: Instant,
    /// Registered workers. Locked only by register, retire and the checks, never by a beat.
    workers: Mutex<Vec<Arc<Slot>>>,
}

/// Per-worker heartbeats that decide whether the daemon may ping the watchdog.
///
/// Cheap to clone (an `Arc`). [`register`](Self::register) gives a worker its
/// [`Heartbeat`]; [`healthy`](Self::healthy) names the workers that have not beaten for
/// longer than a given silence.
#[derive(Debug, Clone)]
pub struct WatchdogFeed {
    inner: Arc<FeedInner>,
}

impl Default for WatchdogFeed {
    fn default() -> Self {
        Self::new()
    }
}

impl WatchdogFeed {
    /// An empty feed whose clock starts now.
    pub fn new() -> Self {
        Self::with_epoch(Instant::now())
    }

    /// An empty feed whose clock starts at `epoch` (beats before it count as at `epoch`).
    pub fn with_epoch(epoch: Instant) -> Self {
        Self {
            inner: Arc::new(FeedInner {
                epoch,
                workers: Mutex::new(Vec::new()),
            }),
        }
    }

    /// The instant the feed's millisecond clock counts from.
    pub fn epoch(&self) -> Instant {
        self.inner.epoch
    }

    /// Registers a worker, alive as of now. Names should be unique (they are what the
    /// status line shows); duplicates are allowed and checked separately.
    pub fn register(&self, name: impl Into<String>) -> Heartbeat {
        self.register_at(name, Instant::now())
    }

    /// Registers a worker, alive as of `now`.
    pub fn register_at(&self, name: impl Into<String>, now: Instant) -> Heartbeat {
        let slot = Arc::new(Slot {
            name: name.into(),
            last_ms: AtomicU64::new(self.inner.ms_since_epoch(now)),
            beats: AtomicU64::new(0),
        });
        self.inner.lock().push(Arc::clone(&slot));
        Heartbeat {
            slot,
            feed: Arc::clone(&self.inner),
        }
    }

    /// `Ok` when every registered worker beat within `max_silence` before `now`, else the
    /// names of those that did not, in registration order.
    pub fn healthy(&self, now: Instant, max_silence: Duration) -> Result<(), Vec<String>> {
        let now_ms = self.inner.ms_since_epoch(now);
        let silent: Vec<String> = self
            .inner
            .lock()
            .iter()
            .filter(|s| silence(now_ms, &s.last_ms) > max_silence)
            .map(|s| s.name.clone())
            .collect();
        if silent.is_empty() {
            Ok(())
        } else {
            Err(silent)
        }
    }

    /// A snapshot of every registered worker at `now`, in registration order.
    pub fn workers(&self, now: Instant) -> Vec<WorkerBeat> {
        let now_ms = self.inner.ms_since_epoch(now);
        self.inner
            .lock()
            .iter()
            .map(|s| WorkerBeat {
                name: s.name.clone(),
                beats: s.beats.load(Ordering::Relaxed),
                silent_for: silence(now_ms, &s.last_ms),
            })
            .collect()
    }
}

impl FeedInner {
    fn ms_since_epoch(&self, t: Instant) -> u64 {
        let ms = t.saturating_duration_since(self.epoch).as_millis();
        u64::try_from(ms).unwrap_or(u64::MAX)
    }

    /// The worker list; a panic elsewhere while it was held does not stop the checks.
    fn lock(&self) -> MutexGuard<'_, Vec<Arc<Slot>>> {
        self.workers.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// How long since the last beat, 0 for a beat "in the future" of `now_ms`.
fn silence(now_ms: u64, last_ms: &AtomicU64) -> Duration {
    Duration::from_millis(now_ms.saturating_sub(last_ms.load(Ordering::Relaxed)))
}

/// One worker's state in [`WatchdogFeed::workers`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorkerBeat {
    pub name: String,
    /// Beats since registration.
    pub beats: u64,
    /// Time since the last beat (or the registration) at the instant asked about.
    pub silent_for: Duration,
}

/// A worker's handle on the [`WatchdogFeed`]. [`beat`](Self::beat) is lock-free (two
/// relaxed atomic operations) and can run after every block.
///
/// Dropping it does **not** unregister the worker, so a worker that dies is reported as
/// silent; a worker that ends on purpose calls [`retire`](Self::retire).
#[derive(Debug)]
pub struct Heartbeat {
    slot: Arc<Slot>,
    feed: Arc<FeedInner>,
}

impl Heartbeat {
    /// Records progress now.
    pub fn beat(&self) {
        self.beat_at(Instant::now());
    }

    /// Records progress at `now`. A beat never moves the last beat back in time.
    pub fn beat_at(&self, now: Instant) {
        let ms = self.feed.ms_since_epoch(now);
        self.slot.last_ms.fetch_max(ms, Ordering::Relaxed);
        self.slot.beats.fetch_add(1, Ordering::Relaxed);
    }

    /// The worker's name.
    pub fn name(&self) -> &str {
        &self.slot.name
    }

    /// Unregisters the worker: it ended on purpose and is no longer watched.
    pub fn retire(self) {
        self.feed.lock().retain(|s| !Arc::ptr_eq(s, &self.slot));
    }
}

impl fmt::Display for WorkerBeat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {} beat(s), last {:.3} s ago",
            self.name,
            self.beats,
            self.silent_for.as_secs_f64()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_is_one_line_and_fits_a_datagram() {
        assert_eq!(status_message("a\nb\r\tc"), "STATUS=a b  c");
        let long = "é".repeat(5000);
        let m = status_message(&long);
        assert!(m.len() <= MAX_DATAGRAM, "{}", m.len());
        assert!(
            m.len() > MAX_DATAGRAM - 2,
            "cut at the last whole character"
        );
        assert!(m.starts_with("STATUS=é"));
    }

    #[test]
    fn first_key_names_the_message() {
        assert_eq!(first_key("READY=1"), "READY");
        assert_eq!(first_key("RELOADING=1\nMONOTONIC_USEC=5"), "RELOADING");
    }

    #[cfg(all(target_os = "linux", target_pointer_width = "64"))]
    #[test]
    fn monotonic_clock_is_read_and_does_not_go_back() {
        let a = monotonic_usec().expect("CLOCK_MONOTONIC");
        let b = monotonic_usec().expect("CLOCK_MONOTONIC");
        assert!(a > 0 && b >= a, "{a} then {b}");
    }

    #[test]
    fn numbers_are_checked_against_their_range() {
        let ok = parse_number(
            OsStr::new("30000000"),
            "WATCHDOG_USEC",
            "x",
            1,
            u64::MAX - 1,
        );
        assert_eq!(ok.ok(), Some(30_000_000));
        for bad in ["0", "-1", " 5", "5s", "", "18446744073709551615"] {
            let r = parse_number(OsStr::new(bad), "WATCHDOG_USEC", "x", 1, u64::MAX - 1);
            assert!(r.is_err(), "{bad:?} accepted");
        }
    }
}
