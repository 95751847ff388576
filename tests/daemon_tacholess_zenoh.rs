//! A machine without an encoder on a real Zenoh network (issue 14 item 2): a `zenohd`
//! router, the `cyclomon run` binary as its client with one `angle_source = "tacholess"`
//! machine, and this test's own client session publishing the streaming simulator's
//! accelerometer batches only (no angle stream), each a separate party on free loopback
//! ports, multicast scouting off:
//!
//! * the status queryable's `tacholess` is locked, at a speed within 0.1 % of the truth;
//! * `/metrics` counts the estimator's windows and says it is locked;
//! * blocks are analysed and judged (the `indicators` topic: a speed within 0.1 % and
//!   every indicator with a level) on the estimated angle alone;
//! * an encoder batch sent to that machine is rejected and counted as
//!   `unexpected_stream` (the machine has no angle stream).
//!
//! `zenohd` comes from `CYCLOMON_TEST_ZENOHD` (set by `scripts/test`); without it the test
//! fails and says so, like the other end-to-end tests. Every wait is bounded; every child
//! is killed and reaped when the test ends ([`ChildGuard`]).

mod common;

use std::fs;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{ChildGuard, DAEMON_WAIT, WAIT, free_port, http_get, loopback};
use cyclomon::drive::DriveGeometry;
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{SimConfig, Simulator};
use cyclomon::service::codec;
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{AngleBatch, IndicatorSet, Level, Status, names};
use cyclomon::service::source::{self, Block, Rate, SampleSource, StreamConfig, ZenohSink};
use prost::Message;
use tokio::time::timeout;

const CYCLOMON: &str = env!("CARGO_BIN_EXE_cyclomon");
const FS: f64 = 20_000.0;
/// The drive's mesh line (order 60) is strong at 4.2 Hz (24 dB over the noise in the
/// estimator's pass band at SNR 15 dB); at 4.0 Hz it is weak (≈ 5 dB, the case of
/// `tests/daemon_tacholess.rs`). This test is about the interfaces, not the estimator's
/// limits.
const SPEED_HZ: f64 = 4.2;
/// Machine seconds published: the estimator's windows are 11.5 s (7 frames of 1.64 s at
/// a 4.0 Hz hint), the first is held until the second confirms it, and a block needs 87
/// revolutions (21 s) of continuous angle: the first block is due after ≈ 35 s.
const SECONDS: f64 = 60.0;
/// Machine seconds per wall-clock second.
const RATE: f64 = 10.0;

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

/// A child whose stdout and stderr go to files in `dir` (read on failure).
fn spawn(dir: &Path, name: &str, cmd: &mut Command) -> ChildGuard {
    let out = fs::File::create(dir.join(format!("{name}.out"))).expect("stdout file");
    let err = fs::File::create(dir.join(format!("{name}.err"))).expect("stderr file");
    ChildGuard(
        cmd.stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} ({cmd:?}): {e}")),
    )
}

/// The last 3000 characters of what `name` wrote to stderr.
fn stderr_tail(dir: &Path, name: &str) -> String {
    let text = fs::read(dir.join(format!("{name}.err"))).unwrap_or_default();
    String::from_utf8_lossy(&text[text.len().saturating_sub(3000)..]).into_owned()
}

/// The value of the sample of `metric` whose labels contain every one of `labels`.
fn metric(body: &str, metric: &str, labels: &[&str]) -> Option<f64> {
    body.lines()
        .filter(|l| {
            l.strip_prefix(metric)
                .is_some_and(|r| r.starts_with('{') || r.starts_with(' '))
        })
        .find(|l| labels.iter().all(|x| l.contains(x)))
        .and_then(|l| l.rsplit(' ').next()?.parse().ok())
}

/// The simulator's accelerometer, without its angle: what a sensor on a machine without
/// an encoder publishes.
struct AccelOnly {
    sim: Simulator,
    left: u64,
}

impl SampleSource for AccelOnly {
    fn sample_rate_hz(&self) -> f64 {
        self.sim.fs_hz()
    }
    fn accel_channels(&self) -> usize {
        1
    }
    fn remaining(&self) -> Option<u64> {
        Some(self.left)
    }
    fn next_block(&mut self, n: usize) -> Option<Block> {
        let n = n.min(usize::try_from(self.left).unwrap_or(usize::MAX));
        if n == 0 {
            return None;
        }
        let (mut accel, mut angle) = (vec![0.0; n], vec![0.0; n]);
        self.sim.next_batch(n, &mut accel, &mut angle);
        self.left -= n as u64;
        Some(Block {
            accel: vec![accel],
            angle_rad: None,
            torque_nm: None,
            pulses: None,
        })
    }
}

async fn status_of(s: &zenoh::Session, topics: &Topics) -> Option<Status> {
    let replies = s
        .get(topics.status("drive1"))
        .timeout(Duration::from_secs(5))
        .await
        .ok()?;
    let reply = timeout(WAIT, replies.recv_async()).await.ok()?.ok()?;
    let sample = reply.result().ok()?;
    codec::decode_status(&sample.encoding().to_string(), &sample.payload().to_bytes()).ok()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tacholess_machine_is_locked_judged_and_refuses_an_encoder_over_zenoh() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let (router, metrics) = (free_port(), free_port());

    // The router.
    let router_cfg = dir.join("router.json5");
    fs::write(
        &router_cfg,
        format!(
            r#"{{
  mode: "router",
  listen: {{ endpoints: ["tcp/127.0.0.1:{router}"] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  plugins_loading: {{ enabled: false }},
}}
"#
        ),
    )
    .expect("write the router config");
    let mut zenohd = spawn(
        dir,
        "zenohd",
        Command::new(zenohd())
            .arg("-c")
            .arg(&router_cfg)
            .arg("--no-multicast-scouting")
            .env("RUST_LOG", "warn"),
    );
    let up = common::wait_until(WAIT, Duration::from_millis(50), || {
        TcpStream::connect(("127.0.0.1", router)).ok()
    });
    assert!(
        up.is_some() && zenohd.is_running(),
        "the router does not listen: {}",
        stderr_tail(dir, "zenohd")
    );

    // The daemon: one machine, no encoder, a hint 5 % below the truth.
    let config = dir.join("cyclomon.toml");
    fs::write(
        &config,
        format!(
            r#"[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{router}"]
listen = []
instance = "tless"

[metrics]
bind = "127.0.0.1:{metrics}"

[logging]
level = "info,zenoh=warn"

[machines.drive1]
drive = "fca25g29"
accel_channels = ["a1"]
torque_nm = 20.0
angle_source = "tacholess"

[machines.drive1.tacholess]
speed_hint_hz = {hint}
"#,
            hint = 4.0
        ),
    )
    .expect("write the daemon config");
    let mut daemon = spawn(
        dir,
        "daemon",
        Command::new(CYCLOMON)
            .args(["run", "--grace-s", "5", "--config"])
            .arg(&config)
            .env_remove("RUST_LOG"),
    );
    let ready = common::wait_until(DAEMON_WAIT, Duration::from_millis(100), || {
        http_get(metrics, "/readyz").filter(|(s, _)| *s == 200)
    });
    assert!(
        ready.is_some(),
        "the daemon's /readyz does not answer 200: {}",
        stderr_tail(dir, "daemon")
    );

    // The sensor side: a client of the router, once the daemon's accel subscription is
    // known to it.
    let topics = Topics::new("cyclomon");
    let endpoint = loopback(router);
    let sensor = common::open_client(&endpoint).await;
    source::wait_connected(&sensor, &endpoint, WAIT)
        .await
        .expect("the sensor session connects to the router");
    assert!(
        source::wait_subscribed(&sensor, &topics.accel("drive1", "a1"), WAIT).await,
        "the daemon's accelerometer subscription reaches the sensor session"
    );
    let indicators = sensor
        .declare_subscriber(topics.indicators("drive1"))
        .await
        .expect("subscribe to the indicators");

    let cfg = SimConfig {
        fs_hz: FS,
        samples: (SECONDS * FS) as u64,
        profile: MotionProfile::Constant { speed_hz: SPEED_HZ },
        torque_nm: 20.0,
        faults: Vec::new(),
        snr_db: Some(15.0),
        seed: 3,
        ..SimConfig::table2()
    };
    let sim = Simulator::new(&DriveGeometry::fca25g29(), &cfg).expect("simulator");
    let stream = StreamConfig {
        topics: topics.clone(),
        machine: "drive1".into(),
        accel_channels: vec!["a1".into()],
        sensor_prefix: "test".into(),
        batch_s: 0.1,
        rate: Rate::Factor(RATE),
        start_ns: cyclomon::service::clock::now_ns(),
        behind_clock: true,
        torque: false,
    };
    let src = AccelOnly {
        sim,
        left: cfg.samples,
    };
    let publish = async {
        let mut sink = ZenohSink { session: &sensor };
        source::publish(
            &mut sink,
            &stream,
            Box::new(src),
            std::future::pending::<()>(),
        )
        .await
    };
    let stats = timeout(Duration::from_secs_f64(SECONDS / RATE) + WAIT, publish)
        .await
        .expect("the stream is published in time")
        .expect("the stream is published");
    assert!(stats.rounds as f64 >= SECONDS / 0.1 - 1.0, "{stats:?}");

    // Blocks, judged, on the estimated angle: the first indicator set.
    let set = timeout(DAEMON_WAIT, async {
        let sample = indicators.recv_async().await.expect("subscriber open");
        codec::decode_protobuf::<IndicatorSet>(
            &sample.encoding().to_string(),
            names::INDICATOR_SET,
            &sample.payload().to_bytes(),
        )
        .expect("the indicator set decodes")
    })
    .await
    .unwrap_or_else(|_| {
        panic!(
            "no block within {DAEMON_WAIT:?} of the end of the stream: {}",
            stderr_tail(dir, "daemon")
        )
    });
    assert!(
        (set.speed_hz - SPEED_HZ).abs() < 1e-3 * SPEED_HZ,
        "block speed {} Hz",
        set.speed_hz
    );
    assert!(!set.indicators.is_empty());
    for i in &set.indicators {
        let level = Level::try_from(i.level).unwrap_or(Level::Unspecified);
        assert!(
            matches!(level, Level::Ok | Level::Alert | Level::Danger),
            "{} not judged: {level:?}",
            i.name
        );
    }

    // The status queryable: locked, at the truth within 0.1 %.
    let st = status_of(&sensor, &topics)
        .await
        .unwrap_or_else(|| panic!("no status reply: {}", stderr_tail(dir, "daemon")));
    let t = st.tacholess.as_ref().expect("a tacholess machine's status");
    assert!(t.locked, "{t:?}");
    assert!(
        (t.speed_hz - SPEED_HZ).abs() < 1e-3 * SPEED_HZ,
        "status speed {} Hz: {t:?}",
        t.speed_hz
    );
    assert!(t.estimates >= 4 && t.failures == 0, "{t:?}");
    assert_eq!(t.channel, "a1");
    assert!(st.blocks_processed >= 1, "{st:?}");

    // The metrics.
    let (code, body) = http_get(metrics, "/metrics").expect("/metrics answers");
    assert_eq!(code, 200);
    let m = "machine=\"drive1\"";
    let estimates = metric(&body, "cyclomon_tacholess_estimates_total", &[m]);
    assert!(
        estimates.is_some_and(|v| v > 0.0),
        "estimates {estimates:?}"
    );
    assert_eq!(metric(&body, "cyclomon_tacholess_locked", &[m]), Some(1.0));
    let speed = metric(&body, "cyclomon_tacholess_speed_hertz", &[m]).expect("speed gauge");
    assert!((speed - SPEED_HZ).abs() < 1e-3 * SPEED_HZ, "{speed}");

    // An encoder batch for a machine without an encoder is refused and counted.
    let unexpected = |body: &str| {
        metric(
            body,
            "cyclomon_batches_rejected_total",
            &[m, "stream=\"encoder\"", "reason=\"unexpected_stream\""],
        )
        .unwrap_or(0.0)
    };
    assert_eq!(unexpected(&body), 0.0);
    let angle = AngleBatch {
        sensor_id: "stray-encoder".into(),
        sequence: 1,
        first_sample_ns: cyclomon::service::clock::now_ns(),
        sample_rate_hz: FS,
        angle_rad: (0..1000)
            .map(|k| std::f64::consts::TAU * SPEED_HZ * k as f64 / FS)
            .collect(),
    };
    sensor
        .put(topics.encoder("drive1"), angle.encode_to_vec())
        .encoding(codec::protobuf_encoding(names::ANGLE_BATCH))
        .await
        .expect("put the encoder batch");
    let counted = common::wait_until(WAIT, Duration::from_millis(100), || {
        let (_, body) = http_get(metrics, "/metrics")?;
        (unexpected(&body) >= 1.0).then_some(())
    });
    assert!(
        counted.is_some(),
        "the encoder batch is not counted as unexpected_stream: {}\n{}",
        http_get(metrics, "/metrics").map_or(String::new(), |(_, b)| b
            .lines()
            .filter(|l| l.starts_with("cyclomon_batches_rejected_total") && l.contains(m))
            .collect::<Vec<_>>()
            .join("\n")),
        stderr_tail(dir, "daemon")
    );
    assert!(daemon.is_running(), "{}", stderr_tail(dir, "daemon"));

    common::close(&sensor).await;
    daemon.signal("TERM");
    assert!(
        daemon.wait_for(WAIT).is_some_and(|s| s.success()),
        "the daemon stops cleanly: {}",
        stderr_tail(dir, "daemon")
    );
}
