//! One pipeline (issue 9): a recording replayed into a real daemon over loopback Zenoh
//! gives, block for block, the indicator values and limits that `cyclomon analyze --json`
//! prints for the same file under the same configuration.
//!
//! Three real processes: `cyclomon run --config C` (a peer listening on a free loopback
//! port), `cyclomon watch --indicators --json` (the daemon's `IndicatorSet` of every block
//! as JSON lines) and `cyclomon replay` (the recording's 0.1 s batches at 5 × real time);
//! then `cyclomon analyze --config C --machine drive1 --json`. The daemon runs its model
//! calibration on another thread, so a block may be judged before it is done (no limits);
//! values are compared for every block, limits and levels wherever the daemon had them.
//!
//! Every child is killed when the test ends, every wait is bounded.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{ChildGuard, DAEMON_WAIT, Lines, free_port, loopback, wait_until};
use serde_json::Value;

/// Waits (bounded) until `cond` holds.
fn wait_for(limit: Duration, cond: impl Fn() -> bool) -> bool {
    wait_until(limit, Duration::from_millis(50), || cond().then_some(())).is_some()
}

const BIN: &str = env!("CARGO_BIN_EXE_cyclomon");

fn cyclomon() -> Command {
    let mut cmd = Command::new(BIN);
    cmd.env_remove("RUST_LOG").stdin(Stdio::null());
    for (k, _) in std::env::vars() {
        if k.starts_with("CYCLOMON__") {
            cmd.env_remove(k);
        }
    }
    cmd
}

fn write_config(path: &Path, zenoh_port: u16) {
    let text = format!(
        "[zenoh]\nlisten = [\"tcp/127.0.0.1:{zenoh_port}\"]\n\
         [metrics]\nbind = \"127.0.0.1:{}\"\n\
         [logging]\nlevel = \"info,zenoh=warn\"\n\
         [machines.drive1]\ndrive = \"fca25g29\"\naccel_channels = [\"a1\"]\n\
         torque_nm = 20.0\nspeed_min_hz = 2.0\nspeed_max_hz = 20.0\n",
        free_port()
    );
    std::fs::write(path, text).expect("write config");
}

/// `(start_s, end_s, [(name, value, alert, danger, level)])` of one block object.
type Block = (
    f64,
    f64,
    Vec<(String, f64, Option<f64>, Option<f64>, String)>,
);

fn block(v: &Value) -> Block {
    let num = |v: &Value| v.as_f64();
    let inds = v["indicators"]
        .as_array()
        .expect("indicators")
        .iter()
        .map(|i| {
            (
                i["name"].as_str().expect("name").to_string(),
                num(&i["value"]).expect("value"),
                num(&i["alert"]),
                num(&i["danger"]),
                i["level"].as_str().unwrap_or("").to_string(),
            )
        })
        .collect();
    (
        num(&v["start_s"]).expect("start_s"),
        num(&v["end_s"]).expect("end_s"),
        inds,
    )
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-300)
}

#[test]
fn a_replayed_recording_gives_the_blocks_analyze_prints() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rec = dir.path().join("run.csv");
    // 40 s at 8 Hz: 320 revolutions, six blocks of 87 with half overlap.
    let st = cyclomon()
        .args([
            "simulate",
            "--speed",
            "8",
            "--seconds",
            "40",
            "--torque",
            "20",
        ])
        .args([
            "--snr-db",
            "10",
            "--fault",
            "housing_pin:severity=20:onset=20",
        ])
        .arg("--out")
        .arg(&rec)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("simulate runs");
    assert!(st.success());
    let config = dir.path().join("cyclomon.toml");
    let port = free_port();
    write_config(&config, port);
    let endpoint = loopback(port);

    // What analyze says of the file under the daemon's configuration.
    let out = cyclomon()
        .args(["analyze", "--json", "--machine", "drive1", "--config"])
        .arg(&config)
        .arg("--input")
        .arg(&rec)
        .output()
        .expect("analyze runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: Value = serde_json::from_slice(&out.stdout).expect("analyze JSON");
    let want: Vec<Block> = json["blocks"]
        .as_array()
        .expect("blocks")
        .iter()
        .map(block)
        .collect();
    assert_eq!(want.len(), 6, "{:?}", json["blocks"]);

    // The daemon, a watcher of its indicator sets, and the replay.
    let mut daemon = cyclomon();
    daemon
        .args(["run", "--grace-s", "5", "--config"])
        .arg(&config)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut daemon = ChildGuard(daemon.spawn().expect("spawn cyclomon run"));
    let daemon_err = Lines::follow(daemon.0.stderr.take().expect("stderr"));
    assert!(
        daemon_err.shows_within("cyclomon is ready", DAEMON_WAIT),
        "daemon not ready:\n{}",
        daemon_err.text()
    );

    let mut watch = cyclomon();
    watch
        .args(["watch", "--indicators", "--json", "--machine", "drive1"])
        .args(["--connect", &endpoint])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut watch = ChildGuard(watch.spawn().expect("spawn cyclomon watch"));
    let watch_out = Lines::follow(watch.0.stdout.take().expect("stdout"));
    let watch_err = Lines::follow(watch.0.stderr.take().expect("stderr"));
    assert!(
        watch_err.show("subscribed to"),
        "watch did not subscribe:\n{}",
        watch_err.text()
    );

    let replay = cyclomon()
        .args(["replay", "--machine", "drive1", "--rate", "5"])
        .args(["--connect", &endpoint, "--input"])
        .arg(&rec)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output()
        .expect("replay runs");
    assert!(
        replay.status.success(),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    assert!(
        wait_for(DAEMON_WAIT, || watch_out.lines().len() >= want.len()),
        "watch printed {} of {} blocks:\n{}\ndaemon:\n{}",
        watch_out.lines().len(),
        want.len(),
        watch_out.text(),
        daemon_err.text()
    );
    let got: Vec<Block> = watch_out
        .lines()
        .iter()
        .map(|l| {
            let v: Value = serde_json::from_str(l).expect("watch JSON");
            assert_eq!(v["machine"], "drive1", "{l}");
            block(&v)
        })
        .collect();
    assert_eq!(got.len(), want.len(), "{}", watch_out.text());

    let mut judged = 0;
    for (k, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(
            close(g.0, w.0) && close(g.1, w.1),
            "block {k}: {g:?} vs {w:?}"
        );
        for (gi, wi) in g.2.iter().zip(&w.2) {
            assert_eq!(gi.0, wi.0);
            assert!(
                close(gi.1, wi.1),
                "block {k} {}: value {} vs {}",
                gi.0,
                gi.1,
                wi.1
            );
        }
        // Limits wherever the daemon's calibration was done when it judged the block.
        if g.2.iter().all(|i| i.2.is_some()) {
            judged += 1;
            for (gi, wi) in g.2.iter().zip(&w.2) {
                let (ga, wa) = (gi.2.expect("alert"), wi.2.expect("analyze has limits"));
                let (gd, wd) = (gi.3.expect("danger"), wi.3.expect("danger"));
                assert!(
                    close(ga, wa) && close(gd, wd),
                    "block {k} {}: {gi:?} vs {wi:?}",
                    gi.0
                );
            }
        }
    }
    // The first block starts the calibration in both; the others are judged.
    assert!(
        judged >= want.len() - 2,
        "judged {judged} of {}",
        want.len()
    );
    // And the fault from 20 s on is raised the same way where both judged every block.
    if judged == want.len() - 1 {
        for (g, w) in got.iter().zip(&want) {
            let levels = |b: &Block| b.2.iter().map(|i| i.4.clone()).collect::<Vec<_>>();
            assert_eq!(levels(g), levels(w));
        }
    }
    daemon.signal("TERM");
    drop(watch);
}
