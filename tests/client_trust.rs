//! Issue 13.3: the clients believe only the daemon. A real `cyclomon run` (peer, on a free
//! loopback port) and, as clients of it in Zenoh client mode, `cyclomon watch`, `cyclomon
//! status` and a rival Rust session that forges what the daemon sends:
//!
//! * an `Alarm` put by the rival, copying the daemon's instance and session id, or naming
//!   no daemon, or naming a daemon whose token is not alive: `watch` prints none of them
//!   and names each on stderr; the daemon's own alarm (the event of an acknowledgement)
//!   is printed with `"trust": "daemon"`, its instance and session id;
//! * a rival queryable on `cyclomon/drive1/status` that copies the daemon's instance and
//!   session id: `status` prints the daemon's reply only, names the conflict with both
//!   origins on stderr, carries it in the JSON line's `conflict`, and exits 3;
//! * a rival that declares a daemon token of its own and answers for the machine: both
//!   are "live daemons", and `status` reports the conflict (exit 3) and shows both.
//!
//! Every wait is bounded; every child is killed when the test ends; loopback only, no
//! multicast scouting.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{ChildGuard, DAEMON_WAIT, Lines, WAIT, free_port, loopback};
use cyclomon::service::codec;
use cyclomon::service::config::AlarmEncoding;
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Alarm, Level, Status};
use cyclomon::service::{probe, session};
use serde_json::Value;
use zenoh::Wait;

const BIN: &str = env!("CARGO_BIN_EXE_cyclomon");

fn write_config(path: &Path, zenoh_port: u16) {
    let metrics = free_port();
    std::fs::write(
        path,
        format!(
            "[zenoh]\nlisten = [\"tcp/127.0.0.1:{zenoh_port}\"]\n\
             [metrics]\nbind = \"127.0.0.1:{metrics}\"\n\
             [logging]\nlevel = \"info,zenoh=warn\"\n"
        ),
    )
    .expect("write config");
}

/// A Zenoh JSON5 file for a client-mode session to `endpoint`: the daemon (a peer) routes
/// between its clients, so the rival's puts and replies reach `watch` and `status`.
fn write_client_config(path: &Path, endpoint: &str) {
    std::fs::write(
        path,
        format!(
            "{{ mode: \"client\", connect: {{ endpoints: [\"{endpoint}\"] }}, \
             scouting: {{ multicast: {{ enabled: false }} }} }}\n"
        ),
    )
    .expect("write client config");
}

fn spawn(args: &[&str]) -> (ChildGuard, Lines, Lines) {
    let mut child = Command::new(BIN)
        .args(args)
        .env_remove("RUST_LOG")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn cyclomon");
    let out = Lines::follow(child.stdout.take().expect("stdout"));
    let err = Lines::follow(child.stderr.take().expect("stderr"));
    (ChildGuard(child), out, err)
}

async fn client_session(client_file: &Path) -> zenoh::Session {
    session::open(session::config_from_file(client_file).expect("client file"))
        .await
        .expect("open the rival session")
}

fn forged(indicator: &str, instance: &str, zid: &str) -> Alarm {
    Alarm {
        machine: "drive1".into(),
        indicator: indicator.into(),
        level: Level::Danger as i32,
        previous_level: Level::Ok as i32,
        value: 9.9,
        alert: 1.0,
        danger: 2.0,
        speed_hz: 4.0,
        torque_nm: 20.0,
        alarm_sequence: 999,
        instance: instance.into(),
        daemon_zid: zid.into(),
        ..Default::default()
    }
}

/// A queryable on `key` answering `status` from `session`.
async fn rival_queryable(
    session: &zenoh::Session,
    key: &str,
    status: Status,
) -> zenoh::query::Queryable<()> {
    session
        .declare_queryable(key)
        .callback(move |query| {
            let (bytes, enc) = codec::encode_status(&status, AlarmEncoding::Protobuf);
            let _ = query
                .reply(query.key_expr().clone(), bytes)
                .encoding(enc)
                .wait();
        })
        .await
        .expect("rival queryable")
}

fn json_lines(text: &str) -> Vec<Value> {
    text.lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_and_status_believe_only_the_daemon_and_flag_a_rival() {
    let dir = tempfile::tempdir().expect("tempdir");
    let port = free_port();
    let endpoint = loopback(port);
    let config = dir.path().join("cyclomon.toml");
    write_config(&config, port);
    let client_file = dir.path().join("client.json5");
    write_client_config(&client_file, &endpoint);
    let client_flag = client_file.to_str().expect("utf-8 path");

    let (_daemon, _, daemon_err) = spawn(&[
        "run",
        "--grace-s",
        "5",
        "--config",
        config.to_str().expect("utf-8 path"),
    ]);
    assert!(
        daemon_err.shows_within("cyclomon is ready.", DAEMON_WAIT),
        "the daemon starts:\n{}",
        daemon_err.text()
    );

    // The daemon as the network sees it: its status names its session, which is the one
    // that answers.
    let topics = Topics::new("cyclomon");
    let rival = client_session(&client_file).await;
    let answers = probe::statuses_sourced(&rival, &topics.status("drive1"), WAIT, |_| {})
        .await
        .expect("status query");
    let (real, replier) = answers.first().cloned().expect("the daemon answers");
    assert_eq!(real.instance, "default");
    assert!(!real.daemon_zid.is_empty(), "{real:?}");
    assert_eq!(replier.as_deref(), Some(real.daemon_zid.as_str()));
    let daemon_zid = real.daemon_zid.clone();

    // --- watch -----------------------------------------------------------------------
    let (_watch, watch_out, watch_err) = spawn(&[
        "watch",
        "--json",
        "--zenoh-config",
        client_flag,
        "--connect",
        &endpoint,
    ]);
    assert!(
        watch_err.show(&format!("daemon default is alive (session {daemon_zid})")),
        "{}",
        watch_err.text()
    );
    let alarm_key = topics.alarm("drive1");
    assert!(
        cyclomon::service::source::wait_subscribed(&rival, &alarm_key, WAIT).await,
        "watch's subscription reaches the rival"
    );
    // Three forgeries: the daemon's instance and session copied (the source info is the
    // rival's), no daemon named, a daemon named whose token is not there.
    let rival_zid = rival.zid().to_string();
    // Each with its own number: watch's advanced subscriber drops a number one source has
    // already delivered before watch sees it (zenoh-ext's own duplicate check).
    for (n, mut a) in [
        forged("forged_copy", "default", &daemon_zid),
        forged("forged_anonymous", "", ""),
        forged("forged_ghost", "ghost", &rival_zid),
    ]
    .into_iter()
    .enumerate()
    {
        a.alarm_sequence += n as u64;
        session::put_alarm(&rival, &alarm_key, &a, AlarmEncoding::Protobuf)
            .await
            .expect("put a forged alarm");
    }
    for (what, why) in [
        ("forged_copy", format!("sent by session {rival_zid}")),
        ("forged_anonymous", "names no daemon session".to_string()),
        (
            "forged_ghost",
            "no live daemon is instance \"ghost\"".to_string(),
        ),
    ] {
        let shown = common::wait_until(WAIT, Duration::from_millis(50), || {
            watch_err
                .lines()
                .into_iter()
                .find(|l| l.contains("dropped an alarm") && l.contains(what))
        });
        let line = shown.unwrap_or_else(|| {
            panic!(
                "watch names the {what} alarm it drops:\n{}",
                watch_err.text()
            )
        });
        assert!(line.contains(&why), "{line}");
    }
    // The daemon's own alarm: the event of an acknowledgement.
    let ack = common::cyclomon_output(&[
        "ack",
        "--machine",
        "drive1",
        "--operator",
        "tester",
        "--zenoh-config",
        client_flag,
        "--connect",
        &endpoint,
    ])
    .await;
    assert!(
        ack.status.success(),
        "{}",
        String::from_utf8_lossy(&ack.stderr)
    );
    assert!(
        watch_out.show("\"reason\":\"acknowledged\""),
        "watch prints the daemon's alarm:\n{}\n{}",
        watch_out.text(),
        watch_err.text()
    );
    // Only the daemon's alarms: what its publisher's cache held when watch joined (the
    // machine's first `not_ok`) and the acknowledgement; none of the forgeries.
    let printed = json_lines(&watch_out.text());
    for a in &printed {
        assert_eq!(
            a["trust"], "daemon",
            "only the daemon's alarms: {printed:?}"
        );
        assert_eq!(a["daemon_zid"], daemon_zid.as_str(), "{a}");
        assert!(
            !a["indicator"].as_str().unwrap_or("").starts_with("forged"),
            "{a}"
        );
    }
    let a = printed
        .iter()
        .find(|a| a["reason"] == "acknowledged")
        .expect("the acknowledgement is printed");
    assert_eq!(a["trust"], "daemon", "{a}");
    assert_eq!(a["instance"], "default", "{a}");
    assert_eq!(a["daemon_zid"], daemon_zid.as_str(), "{a}");
    assert_eq!(a["operator"], "tester", "{a}");

    // --- status: a rival queryable copying the daemon's instance and session ----------
    let mut fake = real.clone();
    fake.level = Level::Danger as i32;
    fake.reason = "forged".into();
    let q = rival_queryable(&rival, &topics.status("drive1"), fake).await;
    let status = common::cyclomon_output(&[
        "status",
        "--machine",
        "drive1",
        "--json",
        "--timeout-s",
        "5",
        "--zenoh-config",
        client_flag,
        "--connect",
        &endpoint,
    ])
    .await;
    let err = String::from_utf8_lossy(&status.stderr).into_owned();
    assert_eq!(status.status.code(), Some(3), "{err}");
    assert!(err.contains("CONFLICT for machine \"drive1\""), "{err}");
    assert!(
        err.contains(&format!("answered by {daemon_zid}"))
            && err.contains(&format!("answered by {rival_zid}")),
        "both origins named: {err}"
    );
    let lines = json_lines(&String::from_utf8_lossy(&status.stdout));
    assert_eq!(lines.len(), 1, "the daemon's reply only: {lines:?}\n{err}");
    let s = &lines[0];
    assert_eq!(s["trust"], "daemon", "{s}");
    assert_eq!(s["replier_zid"], daemon_zid.as_str(), "{s}");
    assert_ne!(
        s["reason"], "forged",
        "the rival's reply is not printed: {s}"
    );
    let conflict = s["conflict"].as_array().expect("conflict list");
    assert_eq!(conflict.len(), 2, "{s}");
    assert!(
        conflict
            .iter()
            .any(|o| o["replier_zid"] == rival_zid.as_str() && o["trust"] == "not_daemon"),
        "{s}"
    );
    drop(q);

    // --- status: a rival with a token of its own answering for the machine -----------
    let _token = common::declare_daemon_token(&rival, "cyclomon", "rival").await;
    let mut second = real.clone();
    second.instance = "rival".into();
    second.daemon_zid.clone_from(&rival_zid);
    let q = rival_queryable(&rival, &topics.status("drive1"), second).await;
    let status = common::cyclomon_output(&[
        "status",
        "--machine",
        "drive1",
        "--timeout-s",
        "5",
        "--zenoh-config",
        client_flag,
        "--connect",
        &endpoint,
    ])
    .await;
    let err = String::from_utf8_lossy(&status.stderr).into_owned();
    let out = String::from_utf8_lossy(&status.stdout).into_owned();
    assert_eq!(status.status.code(), Some(3), "{err}");
    assert!(
        err.contains("CONFLICT for machine \"drive1\": 2 replies"),
        "{err}"
    );
    assert!(
        out.contains("[default ") && out.contains("[rival "),
        "both live instances shown: {out}"
    );
    assert!(out.contains("CONFLICT"), "{out}");
    drop(q);

    // Without the rival, the daemon's answer is plain again (exit 0).
    common::close(&rival).await;
    let status = common::cyclomon_output(&[
        "status",
        "--machine",
        "drive1",
        "--timeout-s",
        "5",
        "--zenoh-config",
        client_flag,
        "--connect",
        &endpoint,
    ])
    .await;
    assert_eq!(
        status.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
}
