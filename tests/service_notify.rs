//! systemd notification against real Unix datagram sockets (a path in a temporary
//! directory and an abstract name): exactly the expected datagrams arrive, in order; the
//! watchdog variables are parsed as systemd means them; no `NOTIFY_SOCKET` is a no-op; a
//! missing socket is an error naming it. The watchdog feed is driven with explicit instants
//! (no sleeps, nothing timed).
//!
//! A datagram sent on a Unix socket is in the receiver's queue when `send` returns, so the
//! tests drain the receiver without waiting and "nothing else arrived" is a `WouldBlock`.

use std::ffi::OsStr;
use std::io::ErrorKind;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::time::{Duration, Instant};

use cyclomon::error::{Classify, ExitCode};
use cyclomon::service::notify::{
    MAX_DATAGRAM, Notifier, NotifyError, WatchdogFeed, WatchdogOutcome, silent_status,
};

const MY_PID: u32 = 4242;

fn os(s: &str) -> Option<&OsStr> {
    Some(OsStr::new(s))
}

/// Every datagram waiting on `rx`, in arrival order.
fn drain(rx: &UnixDatagram) -> Vec<String> {
    rx.set_nonblocking(true).expect("nonblocking");
    let mut out = Vec::new();
    let mut buf = vec![0u8; 2 * MAX_DATAGRAM];
    loop {
        match rx.recv(&mut buf) {
            Ok(n) => out.push(String::from_utf8(buf[..n].to_vec()).expect("utf-8")),
            Err(e) if e.kind() == ErrorKind::WouldBlock => return out,
            Err(e) => panic!("recv: {e}"),
        }
    }
}

fn bind_in(dir: &Path) -> (UnixDatagram, String) {
    let path = dir.join("notify.sock");
    let rx = UnixDatagram::bind(&path).expect("bind");
    (rx, path.to_str().expect("utf-8 path").to_owned())
}

#[test]
fn path_socket_receives_exactly_the_expected_datagrams() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (rx, path) = bind_in(dir.path());
    let n = Notifier::from_values(os(&path), os("30000000"), None, MY_PID).expect("notifier");
    assert!(n.is_enabled());
    assert_eq!(n.socket_name(), Some(path.as_str()));
    assert_eq!(n.watchdog_timeout(), Some(Duration::from_secs(30)));
    assert_eq!(n.watchdog_interval(), Some(Duration::from_secs(15)));

    n.ready().expect("ready");
    n.status("calibrating press3\nstep 2/5\r").expect("status");
    n.watchdog().expect("watchdog");
    n.watchdog_trigger().expect("trigger");
    n.errno(5).expect("errno");
    n.extend_timeout(Duration::from_millis(90_500))
        .expect("extend");
    n.stopping().expect("stopping");

    assert_eq!(
        drain(&rx),
        [
            "READY=1",
            "STATUS=calibrating press3 step 2/5 ",
            "WATCHDOG=1",
            "WATCHDOG=trigger",
            "ERRNO=5",
            "EXTEND_TIMEOUT_USEC=90500000",
            "STOPPING=1",
        ]
    );
}

#[test]
fn reloading_carries_the_monotonic_time() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (rx, path) = bind_in(dir.path());
    let n = Notifier::from_values(os(&path), None, None, MY_PID).expect("notifier");
    n.reloading().expect("reloading");
    n.reloading().expect("reloading");
    n.ready().expect("ready");
    let got = drain(&rx);
    assert_eq!(got.len(), 3, "{got:?}");
    assert_eq!(got[2], "READY=1");
    let stamp = |m: &str| -> u64 {
        let mut lines = m.lines();
        assert_eq!(lines.next(), Some("RELOADING=1"), "{m:?}");
        let us = lines
            .next()
            .and_then(|l| l.strip_prefix("MONOTONIC_USEC="))
            .unwrap_or_else(|| panic!("no MONOTONIC_USEC in {m:?}"));
        assert_eq!(lines.next(), None, "{m:?}");
        us.parse().expect("µs")
    };
    let (a, b) = (stamp(&got[0]), stamp(&got[1]));
    assert!(a > 0 && b >= a, "{a} then {b}");
}

#[cfg(target_os = "linux")]
#[test]
fn abstract_socket_receives_the_datagrams() {
    use std::os::linux::net::SocketAddrExt;
    use std::os::unix::net::SocketAddr;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_nanos();
    let name = format!("cyclomon-notify-test-{}-{nanos}", std::process::id());
    let addr = SocketAddr::from_abstract_name(name.as_bytes()).expect("abstract addr");
    let rx = UnixDatagram::bind_addr(&addr).expect("bind abstract");
    let value = format!("@{name}");
    let n = Notifier::from_values(os(&value), None, None, MY_PID).expect("notifier");
    assert_eq!(n.socket_name(), Some(value.as_str()));
    assert_eq!(n.watchdog_interval(), None, "no WATCHDOG_USEC, no watchdog");
    n.ready().expect("ready");
    n.watchdog()
        .expect("watchdog without a watchdog is a no-op");
    n.status("running").expect("status");
    assert_eq!(drain(&rx), ["READY=1", "STATUS=running"]);
}

#[test]
fn watchdog_pid_of_another_process_disables_the_watchdog() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (rx, path) = bind_in(dir.path());

    let theirs = Notifier::from_values(os(&path), os("30000000"), os("1"), MY_PID).expect("n");
    assert_eq!(theirs.watchdog_interval(), None);
    assert_eq!(theirs.watchdog_timeout(), None);
    theirs.watchdog().expect("watchdog");
    theirs.watchdog_trigger().expect("trigger");
    theirs.ready().expect("ready");
    assert_eq!(drain(&rx), ["READY=1"], "only READY=1, no watchdog message");

    let ours = Notifier::from_values(os(&path), os("30000000"), os("4242"), MY_PID).expect("n");
    assert_eq!(ours.watchdog_interval(), Some(Duration::from_secs(15)));
    ours.watchdog().expect("watchdog");
    assert_eq!(drain(&rx), ["WATCHDOG=1"]);
}

#[test]
fn without_notify_socket_every_call_is_a_no_op() {
    for socket in [None, os("")] {
        let n = Notifier::from_values(socket, os("not even a number"), os("x"), MY_PID)
            .expect("no socket: the watchdog variables are not looked at");
        assert!(!n.is_enabled());
        assert_eq!(n.socket_name(), None);
        assert_eq!(n.watchdog_interval(), None);
        n.ready().expect("ready");
        n.reloading().expect("reloading");
        n.status("x").expect("status");
        n.watchdog().expect("watchdog");
        n.watchdog_trigger().expect("trigger");
        n.errno(2).expect("errno");
        n.stopping().expect("stopping");
    }
    let d = Notifier::disabled();
    assert!(!d.is_enabled());
    d.ready().expect("ready");
}

#[test]
fn a_missing_socket_is_an_error_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("no-such.sock");
    let path = path.to_str().expect("utf-8");
    let n = Notifier::from_values(os(path), None, None, MY_PID).expect("set-up does not connect");
    let err = n.ready().expect_err("nobody listens");
    assert!(matches!(err, NotifyError::Send { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(msg.contains(path), "{msg}");
    assert!(msg.contains("READY"), "{msg}");
    assert_eq!(err.exit_code(), ExitCode::Runtime);
}

#[test]
fn bad_variables_are_errors_naming_them() {
    type Case<'a> = (
        Option<&'a OsStr>,
        Option<&'a OsStr>,
        Option<&'a OsStr>,
        &'a str,
    );
    let cases: [Case; 7] = [
        (os("run/notify"), None, None, "NOTIFY_SOCKET=\"run/notify\""),
        (os("@"), None, None, "NOTIFY_SOCKET=\"@\""),
        (os("vsock:2:1"), None, None, "NOTIFY_SOCKET"),
        (os("/run/n"), os("abc"), None, "WATCHDOG_USEC=\"abc\""),
        (os("/run/n"), os("0"), None, "WATCHDOG_USEC=\"0\""),
        (os("/run/n"), None, os("-3"), "WATCHDOG_PID=\"-3\""),
        (os("/run/n"), None, os("0"), "WATCHDOG_PID=\"0\""),
    ];
    for (socket, usec, pid, needle) in cases {
        let err = Notifier::from_values(socket, usec, pid, MY_PID).expect_err(needle);
        let msg = err.to_string();
        assert!(msg.contains(needle), "{needle}: {msg}");
        assert_eq!(err.exit_code(), ExitCode::Runtime);
    }
    let long = format!("/{}", "a".repeat(200));
    let err = Notifier::from_values(os(&long), None, None, MY_PID).expect_err("too long");
    assert!(err.to_string().contains(&long), "{err}");
}

#[test]
fn feed_reports_a_silent_worker_and_not_an_active_one() {
    let t0 = Instant::now();
    let feed = WatchdogFeed::with_epoch(t0);
    let s = |secs: u64| t0 + Duration::from_secs(secs);
    let max = Duration::from_secs(15);
    let active = feed.register_at("press3", t0);
    let wedged = feed.register_at("press4", t0);
    assert_eq!(
        feed.healthy(s(15), max),
        Ok(()),
        "exactly max_silence is not silent"
    );

    active.beat_at(s(10));
    active.beat_at(s(20));
    assert_eq!(feed.healthy(s(20), max), Err(vec!["press4".to_owned()]));

    // A beat from the past does not move the last beat back.
    active.beat_at(s(1));
    let w = feed.workers(s(30));
    assert_eq!(w[0].name, "press3");
    assert_eq!(w[0].beats, 3);
    assert_eq!(w[0].silent_for, Duration::from_secs(10));
    assert_eq!(w[1].silent_for, Duration::from_secs(30));

    wedged.beat_at(s(30));
    assert_eq!(feed.healthy(s(30), max), Ok(()));
    assert_eq!(
        feed.healthy(s(36), max),
        Err(vec!["press3".to_owned()]),
        "press3 last beat at 20 s"
    );
}

#[test]
fn a_dropped_heartbeat_stays_watched_a_retired_one_does_not() {
    let t0 = Instant::now();
    let feed = WatchdogFeed::with_epoch(t0);
    let max = Duration::from_secs(5);
    let later = t0 + Duration::from_secs(60);
    drop(feed.register_at("crashed", t0));
    feed.register_at("finished", t0).retire();
    assert_eq!(feed.healthy(later, max), Err(vec!["crashed".to_owned()]));
    assert_eq!(feed.workers(later).len(), 1);
    let empty = WatchdogFeed::with_epoch(t0);
    assert_eq!(
        empty.healthy(later, max),
        Ok(()),
        "no workers, nothing silent"
    );
}

#[test]
fn beats_from_many_threads_all_count() {
    let feed = WatchdogFeed::new();
    let hb = feed.register("worker");
    std::thread::scope(|scope| {
        for _ in 0..4 {
            scope.spawn(|| {
                for _ in 0..10_000 {
                    hb.beat();
                }
            });
        }
    });
    assert_eq!(feed.workers(feed.epoch())[0].beats, 40_000);
}

#[test]
fn feed_watchdog_pings_only_when_healthy() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (rx, path) = bind_in(dir.path());
    let n = Notifier::from_values(os(&path), os("30000000"), None, MY_PID).expect("notifier");
    let max = n.watchdog_interval().expect("interval");
    let t0 = Instant::now();
    let feed = WatchdogFeed::with_epoch(t0);
    let a = feed.register_at("press3", t0);
    let _b = feed.register_at("press4", t0);

    let at = t0 + Duration::from_secs(10);
    assert_eq!(
        n.feed_watchdog(&feed, at, max).expect("send"),
        WatchdogOutcome::Fed
    );
    assert_eq!(drain(&rx), ["WATCHDOG=1"]);

    let at = t0 + Duration::from_secs(20);
    a.beat_at(at);
    let silent = vec!["press4".to_owned()];
    assert_eq!(
        n.feed_watchdog(&feed, at, max).expect("send"),
        WatchdogOutcome::Withheld(silent.clone())
    );
    let expected = format!("STATUS={}", silent_status(&silent, max));
    assert_eq!(drain(&rx), [expected.as_str()]);
    assert_eq!(
        expected,
        "STATUS=watchdog withheld: no progress for more than 15 s from worker(s) press4"
    );
}
