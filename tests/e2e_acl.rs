//! End-to-end test of the site's access control with the real router: `zenohd` started with
//! the shipped `deploy/zenoh/zenohd.json5` (user/password) or `deploy/zenoh/zenohd-tls.json5`
//! (mutual TLS, certificates made here with `openssl`), `cyclomon run` as a child process
//! with the shipped daemon client file (`deploy/zenoh/clients/daemon.json5` or
//! `clients-tls/daemon.json5`), `cyclomon simulate --publish` with the sensor file of machine
//! drive1 as the sensors (a housing-pin fault, so the daemon raises a real alarm), and Rust
//! Zenoh sessions in client mode with the files of each role: sensors of drive1 and drive2,
//! two observers and an operator. The shipped files are used as they are, but for the
//! router's listen endpoint, its password file or certificate paths (given with `--cfg`),
//! and in the client files the endpoint, the password or the certificate paths (replaced in
//! the text).
//!
//! Checks, each right and each denial of docs/deploy.md §2:
//! * the daemon gets its session and becomes ready (the rules let it declare everything);
//! * a sensor's put on its own machine's key reaches the daemon; its put on another
//!   machine's key, and an observer's put on a sensor key, do not;
//! * the daemon's alarms, indicator sets and spectra reach an observer; the same keys put
//!   by a sensor, an observer or an operator (a forged alarm) never do;
//! * the daemon's status and history replies reach an observer; a queryable declared by a
//!   sensor, an observer or an operator on the same keys (a rival status reply) is never
//!   asked and never answers;
//! * the daemon's liveliness token is seen; a token declared by anyone else is not;
//! * the daemon's alarm cache (zenoh-ext advanced publisher) answers an observer's advanced
//!   subscriber declared after the alarm (a late joiner gets it); a rival cache declared by
//!   an observer (its queryable, token and heartbeat) is never asked and never heard;
//! * an operator's acknowledgement (put and query) reaches the daemon and clears the
//!   latched alarm; an observer's or a sensor's never reaches it.
//!
//! A denial is shown by the legitimate receiver not seeing the message within [`QUIET`],
//! while a control message on an allowed path, sent right after, is seen. Every wait is
//! bounded; every child is killed and reaped when the test ends; everything is on loopback.
//!
//! `zenohd` comes from `CYCLOMON_TEST_ZENOHD` (set by `scripts/test`); `openssl` from PATH.

mod common;

use std::fs;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use common::{
    ChildGuard, DAEMON_WAIT, WAIT, close, free_port, http_get, wait_until, wait_until_async,
};
use cyclomon::service::codec::protobuf_encoding;
use cyclomon::service::proto::{
    Acknowledgement, AcknowledgementResult, Alarm, AlarmHistory, Level, Status, names,
};
use prost::Message;
use zenoh::Session;
use zenoh::query::ConsolidationMode;
use zenoh_ext::{
    AdvancedPublisherBuilderExt, AdvancedSubscriberBuilderExt, CacheConfig, HistoryConfig,
    MissDetectionConfig, RecoveryConfig,
};

const CYCLOMON: &str = env!("CARGO_BIN_EXE_cyclomon");

/// How long a message that the router must drop is waited for before the check concludes it
/// was dropped. Over loopback an allowed message takes milliseconds; the control message
/// sent right after each such wait shows the path was open meanwhile.
const QUIET: Duration = Duration::from_secs(2);

/// The two variants run one after the other: each runs a daemon and a simulator, which is
/// enough load for a shared 2-core machine.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Variant {
    Password,
    MutualTls,
}

/// The roles of the test's clients: the name is the username or the certificate's CN, and
/// the file in `deploy/zenoh/clients{,-tls}/` it starts from.
const ROLES: [(&str, &str); 6] = [
    ("cyclomon", "daemon"),
    ("sensor-drive1", "sensor"),
    ("sensor-drive2", "sensor"),
    ("observer", "observer"),
    ("operator", "operator"),
    // A name the router does not know: a valid certificate or a wrong password, no rights.
    ("stranger", "observer"),
];

fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(path)
}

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

fn run(cmd: &mut Command) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e} (openssl must be on PATH)"));
    assert!(
        out.status.success(),
        "{cmd:?}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A test CA, the router's certificate (for 127.0.0.1 and localhost) and one client
/// certificate per role name (CN = the name), as PEM files `{name}.pem`, `{name}-key.pem`
/// in `dir`. EC P-256 keys in PKCS#8, valid for a day.
fn make_certificates(dir: &Path) {
    let ssl = |args: &[&str]| run(Command::new("openssl").args(args).current_dir(dir));
    ssl(&[
        "req",
        "-x509",
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:P-256",
        "-nodes",
        "-keyout",
        "ca-key.pem",
        "-out",
        "ca.pem",
        "-days",
        "1",
        "-subj",
        "/CN=cyclomon-test-ca",
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
    ]);
    fs::write(
        dir.join("server.ext"),
        "basicConstraints=CA:FALSE\nsubjectAltName=IP:127.0.0.1,DNS:localhost\n\
         extendedKeyUsage=serverAuth\n",
    )
    .expect("write server.ext");
    fs::write(
        dir.join("client.ext"),
        "basicConstraints=CA:FALSE\nextendedKeyUsage=clientAuth\n",
    )
    .expect("write client.ext");
    let names = std::iter::once("router").chain(ROLES.iter().map(|(n, _)| *n));
    for name in names {
        let (key, csr, pem) = (
            format!("{name}-key.pem"),
            format!("{name}.csr"),
            format!("{name}.pem"),
        );
        let subj = format!("/CN={name}");
        ssl(&[
            "req",
            "-new",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:P-256",
            "-nodes",
            "-keyout",
            &key,
            "-out",
            &csr,
            "-subj",
            &subj,
        ]);
        let ext = if name == "router" {
            "server.ext"
        } else {
            "client.ext"
        };
        ssl(&[
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca-key.pem",
            "-CAcreateserial",
            "-days",
            "1",
            "-out",
            &pem,
            "-extfile",
            ext,
        ]);
    }
}

fn password(name: &str) -> String {
    format!("{name}-test-secret")
}

/// `text` with `from` replaced by `to`; panics if `from` is not in it (the shipped file
/// changed and the test would no longer use it as shipped).
fn replace(text: &str, from: &str, to: &str, file: &str) -> String {
    assert!(text.contains(from), "{file} no longer contains {from:?}");
    text.replace(from, to)
}

/// The running site: router, daemon, client files.
struct Site {
    dir: PathBuf,
    endpoint: String,
    metrics_port: u16,
    /// Killed in reverse order: the daemon before the router.
    procs: Vec<ChildGuard>,
}

impl Drop for Site {
    fn drop(&mut self) {
        while self.procs.pop().is_some() {}
    }
}

impl Site {
    fn client_file(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.json5"))
    }

    fn log(&self, name: &str) -> String {
        fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default()
    }

    fn tail(&self, name: &str) -> String {
        let log = self.log(name);
        log[log.len().saturating_sub(3000)..].to_string()
    }

    fn spawn(&mut self, name: &str, cmd: &mut Command) {
        let log = fs::File::create(self.dir.join(format!("{name}.log"))).expect("log file");
        let err = log.try_clone().expect("log file");
        let child = cmd
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} ({cmd:?}): {e}"));
        self.procs.push(ChildGuard(child));
    }

    /// Starts zenohd with the shipped config, writes every role's client file and starts
    /// the daemon with its file, waiting until it is ready.
    fn start(variant: Variant, dir: &Path) -> Self {
        let port = free_port();
        let (scheme, shipped_router, clients) = match variant {
            Variant::Password => ("tcp", "deploy/zenoh/zenohd.json5", "deploy/zenoh/clients"),
            Variant::MutualTls => (
                "tls",
                "deploy/zenoh/zenohd-tls.json5",
                "deploy/zenoh/clients-tls",
            ),
        };
        let endpoint = format!("{scheme}/127.0.0.1:{port}");
        let mut site = Site {
            dir: dir.to_path_buf(),
            endpoint: endpoint.clone(),
            metrics_port: free_port(),
            procs: Vec::new(),
        };

        // The router.
        let mut router = Command::new(zenohd());
        router
            .arg("-c")
            .arg(repo(shipped_router))
            .arg("--cfg")
            .arg(format!("listen/endpoints:[\"{endpoint}\"]"))
            .env("RUST_LOG", "warn,zenoh::net::routing::interceptor=debug");
        let cert_dir = dir.join("tls");
        match variant {
            Variant::Password => {
                let users: String = ROLES
                    .iter()
                    .filter(|(n, _)| *n != "stranger")
                    .map(|(n, _)| format!("{n}:{}\n", password(n)))
                    .collect();
                let path = dir.join("users.txt");
                fs::write(&path, users).expect("write the users file");
                router.arg("--cfg").arg(format!(
                    "transport/auth/usrpwd/dictionary_file:\"{}\"",
                    path.display()
                ));
            }
            Variant::MutualTls => {
                fs::create_dir_all(&cert_dir).expect("tls dir");
                make_certificates(&cert_dir);
                for (key, file) in [
                    ("root_ca_certificate", "ca.pem"),
                    ("listen_certificate", "router.pem"),
                    ("listen_private_key", "router-key.pem"),
                ] {
                    router.arg("--cfg").arg(format!(
                        "transport/link/tls/{key}:\"{}\"",
                        cert_dir.join(file).display()
                    ));
                }
            }
        }
        site.spawn("zenohd", &mut router);
        let listening = wait_until(WAIT, Duration::from_millis(100), || {
            TcpStream::connect(("127.0.0.1", port)).ok()
        });
        assert!(
            listening.is_some(),
            "zenohd with {shipped_router} does not listen on {endpoint}:\n{}",
            site.tail("zenohd")
        );

        // The clients' files: the shipped ones with this router's endpoint and credentials.
        for (name, role) in ROLES {
            let file = format!("{clients}/{role}.json5");
            let text = fs::read_to_string(repo(&file)).expect("read a shipped client file");
            let shipped_endpoint = format!(
                "\"{scheme}/127.0.0.1:{}\"",
                match variant {
                    Variant::Password => 7447,
                    Variant::MutualTls => 7448,
                }
            );
            let mut text = replace(&text, &shipped_endpoint, &format!("\"{endpoint}\""), &file);
            let shipped_name = if role == "daemon" {
                "cyclomon"
            } else if role == "sensor" {
                "sensor-drive1"
            } else {
                role
            };
            match variant {
                Variant::Password => {
                    text = replace(
                        &text,
                        &format!("user: \"{shipped_name}\""),
                        &format!("user: \"{name}\""),
                        &file,
                    );
                    text = replace(
                        &text,
                        "\"CHANGE-ME\"",
                        &format!("\"{}\"", password(name)),
                        &file,
                    );
                }
                Variant::MutualTls => {
                    text = replace(
                        &text,
                        "/etc/zenoh/tls/ca.pem",
                        &cert_dir.join("ca.pem").display().to_string(),
                        &file,
                    );
                    for suffix in [".pem", "-key.pem"] {
                        text = replace(
                            &text,
                            &format!("/etc/zenoh/tls/{shipped_name}{suffix}"),
                            &cert_dir
                                .join(format!("{name}{suffix}"))
                                .display()
                                .to_string(),
                            &file,
                        );
                    }
                }
            }
            fs::write(site.client_file(name), text).expect("write a client file");
        }

        // The daemon, a client of the router with its file; alarms latch until acknowledged.
        let config = dir.join("cyclomon.toml");
        fs::write(
            &config,
            format!(
                r#"[zenoh]
zenoh_config = "{}"

[metrics]
bind = "127.0.0.1:{}"

[logging]
level = "info,zenoh=warn"

[alarms]
latching = true

[machines.drive1]
drive = "fca25g29"
accel_channels = ["a1"]
torque_nm = 20.0
"#,
                site.client_file("cyclomon").display(),
                site.metrics_port
            ),
        )
        .expect("write the daemon config");
        site.spawn(
            "daemon",
            Command::new(CYCLOMON)
                .args(["run", "--grace-s", "10", "--config"])
                .arg(&config)
                .env_remove("RUST_LOG")
                .env_remove("NOTIFY_SOCKET"),
        );
        let ready = wait_until(DAEMON_WAIT, Duration::from_millis(200), || {
            http_get(site.metrics_port, "/readyz").filter(|(s, _)| *s == 200)
        });
        assert!(
            ready.is_some(),
            "the daemon with {clients}/daemon.json5 is not ready within {DAEMON_WAIT:?}:\n{}\n--- zenohd ---\n{}",
            site.tail("daemon"),
            site.tail("zenohd")
        );
        site
    }

    async fn open(&self, name: &str) -> Session {
        let config = zenoh::Config::from_file(self.client_file(name))
            .unwrap_or_else(|e| panic!("{name}'s client file: {e}"));
        tokio::time::timeout(WAIT, zenoh::open(config))
            .await
            .unwrap_or_else(|_| panic!("{name}: no session within {WAIT:?}"))
            .unwrap_or_else(|e| panic!("{name}: cannot open the session: {e}"))
    }

    /// A daemon metric summed over the lines that contain every one of `labels`.
    fn metric(&self, name: &str, labels: &[&str]) -> f64 {
        let (_, body) = http_get(self.metrics_port, "/metrics").expect("GET /metrics");
        body.lines()
            .filter(|l| l.starts_with(name) && labels.iter().all(|x| l.contains(x)))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum()
    }

    fn unknown_machine_rejects(&self) -> f64 {
        self.metric(
            "cyclomon_batches_rejected_total",
            &["reason=\"unknown_machine\""],
        )
    }
}

/// Every sample a subscriber got: (key, payload).
type Got = Arc<Mutex<Vec<(String, Vec<u8>)>>>;

async fn collect(session: &Session, keys: &[&str]) -> (Got, Vec<zenoh::pubsub::Subscriber<()>>) {
    let got: Got = Arc::default();
    let mut subs = Vec::new();
    for key in keys {
        let g = Arc::clone(&got);
        let sub = session
            .declare_subscriber(*key)
            .callback(move |s| {
                g.lock()
                    .unwrap()
                    .push((s.key_expr().to_string(), s.payload().to_bytes().to_vec()));
            })
            .await
            .unwrap_or_else(|e| panic!("declare_subscriber {key}: {e}"));
        subs.push(sub);
    }
    (got, subs)
}

/// Every Ok reply of one query (no consolidation: a rival reply on the same key would
/// otherwise replace the daemon's): (key, payload). The query ends after `timeout`.
async fn get_all(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
) -> Vec<(String, Vec<u8>)> {
    let mut get = session
        .get(key)
        .consolidation(ConsolidationMode::None)
        .timeout(timeout);
    if let Some(p) = payload {
        get = get
            .payload(p)
            .encoding(protobuf_encoding(names::ACKNOWLEDGEMENT));
    }
    let replies = get.await.unwrap_or_else(|e| panic!("get {key}: {e}"));
    let mut out = Vec::new();
    let deadline = tokio::time::Instant::now() + timeout + WAIT;
    while let Ok(Ok(r)) = tokio::time::timeout_at(deadline, replies.recv_async()).await {
        if let Ok(s) = r.result() {
            out.push((s.key_expr().to_string(), s.payload().to_bytes().to_vec()));
        }
    }
    out
}

/// [`get_all`] until a round brings a reply (at most three rounds of `QUIET`): a daemon
/// busy under the load of a shared machine may miss one round's timeout, and a rival's reply
/// would show in the round that is returned as in any other.
async fn get_answered(session: &Session, key: &str) -> Vec<(String, Vec<u8>)> {
    for _ in 0..2 {
        let replies = get_all(session, key, None, QUIET).await;
        if !replies.is_empty() {
            return replies;
        }
    }
    get_all(session, key, None, QUIET).await
}

/// An acknowledgement of `indicator` on drive1 by `operator`.
fn ack(operator: &str, indicator: &str) -> Vec<u8> {
    Acknowledgement {
        machine: "drive1".into(),
        indicator: indicator.into(),
        operator: operator.into(),
        note: "e2e_acl".into(),
        time_ns: 0,
    }
    .encode_to_vec()
}

fn forged(by: &str) -> Vec<u8> {
    format!("forged by {by}").into_bytes()
}

/// The forged samples `got` holds, each (key, text) once.
fn has_forged(got: &Got) -> Vec<(String, String)> {
    got.lock()
        .unwrap()
        .iter()
        .filter(|(_, p)| p.starts_with(b"forged"))
        .map(|(k, p)| (k.clone(), String::from_utf8_lossy(p).into_owned()))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect()
}

async fn site_enforces_every_role(variant: Variant) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let mut site = Site::start(variant, tmp.path());
    let endpoint = site.endpoint.clone();

    let sensor1 = site.open("sensor-drive1").await;
    let sensor2 = site.open("sensor-drive2").await;
    let observer = site.open("observer").await;
    let watcher = site.open("observer").await;
    let operator = site.open("operator").await;

    // --- sensors: own machine's keys only --------------------------------------------
    // drive2 is not a machine of the daemon: a batch that reaches it is counted as
    // `unknown_machine`, which shows whether the router let the put through.
    let base = site.unknown_machine_rejects();
    let seen = wait_until_async(WAIT, Duration::from_millis(200), async || {
        sensor2
            .put("cyclomon/drive2/accel/a1", b"x".to_vec())
            .await
            .expect("put");
        (site.unknown_machine_rejects() > base).then_some(())
    })
    .await;
    assert!(
        seen.is_some(),
        "sensor-drive2's put on cyclomon/drive2/accel/a1 never reached the daemon"
    );
    tokio::time::sleep(QUIET).await;
    let base = site.unknown_machine_rejects();
    for s in [&sensor1, &observer, &operator] {
        for key in [
            "cyclomon/drive2/accel/a1",
            "cyclomon/drive2/encoder",
            "cyclomon/drive2/torque",
        ] {
            s.put(key, b"x".to_vec()).await.expect("put");
        }
    }
    tokio::time::sleep(QUIET).await;
    assert_eq!(
        site.unknown_machine_rejects(),
        base,
        "a put on drive2's sensor keys by sensor-drive1, an observer or an operator reached the daemon"
    );
    sensor2
        .put("cyclomon/drive2/tacho", b"x".to_vec())
        .await
        .expect("put");
    let seen = wait_until(WAIT, Duration::from_millis(100), || {
        (site.unknown_machine_rejects() > base).then_some(())
    });
    assert!(
        seen.is_some(),
        "the control put of sensor-drive2 after the denials was not seen"
    );

    // --- results: the daemon's reach the observer, nobody else's -----------------------
    let (results, _subs) = collect(
        &watcher,
        &[
            "cyclomon/*/alarm",
            "cyclomon/*/indicators",
            "cyclomon/*/spectrum",
        ],
    )
    .await;
    // Subscriptions reach the router's routing table asynchronously.
    tokio::time::sleep(Duration::from_millis(500)).await;
    // (Not the watcher itself: a session delivers its own puts to its own subscribers
    // without the router.)
    let forgers: [(&str, &Session); 4] = [
        ("sensor-drive1", &sensor1),
        ("sensor-drive2", &sensor2),
        ("observer", &observer),
        ("operator", &operator),
    ];
    let forge = async || {
        for (who, s) in forgers {
            for key in [
                "cyclomon/drive1/alarm",
                "cyclomon/drive1/indicators",
                "cyclomon/drive1/spectrum",
            ] {
                s.put(key, forged(who)).await.expect("put");
            }
        }
    };
    forge().await;

    // The sensors: `cyclomon simulate --publish` with drive1's sensor file, a fault that
    // raises the housing-pin alarm.
    site.spawn(
        "simulate",
        Command::new(CYCLOMON)
            .args([
                "simulate",
                "--publish",
                "--machine",
                "drive1",
                "--connect",
                &endpoint,
            ])
            .arg("--zenoh-config")
            .arg(site.client_file("sensor-drive1"))
            .args([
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
    let raised = wait_until_async(DAEMON_WAIT, Duration::from_millis(200), async || {
        forge().await;
        let got = results.lock().unwrap().clone();
        got.iter()
            .filter(|(k, _)| k == "cyclomon/drive1/alarm")
            .filter_map(|(_, p)| Alarm::decode(p.as_slice()).ok())
            .find(|a| {
                (a.level == Level::Alert as i32 || a.level == Level::Danger as i32) && a.latched
            })
    })
    .await;
    let Some(raised) = raised else {
        panic!(
            "no latched alarm raised by the daemon reached the observer within {DAEMON_WAIT:?}\n--- daemon ---\n{}\n--- simulate ---\n{}",
            site.tail("daemon"),
            site.tail("simulate")
        );
    };
    // Forged puts after the alarm too, then a quiet time.
    forge().await;
    tokio::time::sleep(QUIET).await;
    let forged_seen = has_forged(&results);
    assert!(
        forged_seen.is_empty(),
        "the router let forged results through to an observer: {forged_seen:?}"
    );
    let keys: Vec<String> = results
        .lock()
        .unwrap()
        .iter()
        .map(|(k, _)| k.clone())
        .collect();
    for key in ["cyclomon/drive1/indicators", "cyclomon/drive1/spectrum"] {
        assert!(
            keys.iter().any(|k| k == key),
            "the daemon's {key} never reached the observer"
        );
    }

    // --- the alarm cache: a late observer catches up from the daemon's, nobody else's -----
    // An observer's rival cache on drive1's alarm key: a forged alarm in it, its queryable,
    // token and heartbeat declared (all refused by the router).
    let rival_cache = observer
        .declare_publisher("cyclomon/drive1/alarm")
        .cache(CacheConfig::default().max_samples(10))
        .sample_miss_detection(MissDetectionConfig::default().heartbeat(Duration::from_millis(200)))
        .publisher_detection()
        .await
        .expect("declare the rival cache");
    rival_cache
        .put(forged("observer-cache"))
        .await
        .expect("put into the rival cache");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let late: Got = Arc::default();
    let sink = Arc::clone(&late);
    let late_sub = watcher
        .declare_subscriber("cyclomon/drive1/alarm")
        .history(HistoryConfig::default().detect_late_publishers())
        .recovery(RecoveryConfig::default().heartbeat())
        .callback(move |s| {
            sink.lock()
                .unwrap()
                .push((s.key_expr().to_string(), s.payload().to_bytes().to_vec()));
        })
        .await
        .expect("declare the late advanced subscriber");
    let caught_up = wait_until(WAIT, Duration::from_millis(100), || {
        late.lock()
            .unwrap()
            .iter()
            .filter_map(|(_, p)| Alarm::decode(p.as_slice()).ok())
            .any(|a| a.alarm_sequence == raised.alarm_sequence && a.machine == "drive1")
            .then_some(())
    });
    assert!(
        caught_up.is_some(),
        "an observer's advanced subscriber declared after the alarm did not get it from the daemon's cache"
    );
    rival_cache
        .put(forged("observer-cache"))
        .await
        .expect("put into the rival cache");
    tokio::time::sleep(QUIET).await;
    let forged_seen = has_forged(&late);
    assert!(
        forged_seen.is_empty(),
        "the router let a rival alarm cache through to an observer: {forged_seen:?}"
    );
    drop(late_sub);
    drop(rival_cache);

    // --- queries: only the daemon answers -----------------------------------------------
    // Rival queryables on the daemon's keys. The watcher asks: a session answers its own
    // queries from its own queryables without the router, so no rival is declared on it,
    // and none on the acknowledgement key on a session that sends acknowledgements.
    let mut rivals = Vec::new();
    let rival_keys = [
        "cyclomon/drive1/status",
        "cyclomon/drive1/alarm/history",
        "cyclomon/drive9/status",
    ];
    let rival_sets: [(&str, &Session, &[&str]); 4] = [
        ("sensor-drive1", &sensor1, &rival_keys),
        ("observer", &observer, &rival_keys),
        ("operator", &operator, &rival_keys),
        ("sensor-drive2", &sensor2, &["cyclomon/drive1/alarm/ack"]),
    ];
    for (who, s, keys) in rival_sets {
        for &key in keys {
            let payload = forged(who);
            let reply_key = key.to_string();
            let q = s
                .declare_queryable(key)
                .callback(move |query| {
                    let _ = zenoh::Wait::wait(query.reply(reply_key.as_str(), payload.clone()));
                })
                .await
                .expect("declare_queryable");
            rivals.push(q);
        }
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let replies = get_answered(&watcher, "cyclomon/*/status").await;
    let statuses: Vec<Status> = replies
        .iter()
        .filter_map(|(_, p)| Status::decode(p.as_slice()).ok())
        .filter(|s| s.machine == "drive1")
        .collect();
    assert!(
        replies.len() == 1 && statuses.len() == 1 && replies[0].0 == "cyclomon/drive1/status",
        "a status query must get the daemon's reply only, got {:?}",
        replies
            .iter()
            .map(|(k, p)| (k, String::from_utf8_lossy(p)))
            .collect::<Vec<_>>()
    );
    let replies = get_answered(&watcher, "cyclomon/drive1/alarm/history").await;
    let history: Vec<AlarmHistory> = replies
        .iter()
        .filter_map(|(_, p)| AlarmHistory::decode(p.as_slice()).ok())
        .filter(|h| h.machine == "drive1" && !h.alarms.is_empty())
        .collect();
    assert!(
        replies.len() == 1 && history.len() == 1,
        "a history query must get the daemon's reply only, got {} replies",
        replies.len()
    );
    let replies = get_all(&watcher, "cyclomon/drive9/status", None, QUIET).await;
    assert!(
        replies.is_empty(),
        "a rival queryable on cyclomon/drive9/status answered: {replies:?}"
    );

    // --- liveliness: the daemon's token only ---------------------------------------------
    let mut tokens = Vec::new();
    for s in [&sensor1, &observer, &operator] {
        // What a rival would declare: a daemon token of its own session.
        let key = format!("cyclomon/@daemon/forged/{}", s.zid());
        tokens.push(
            s.liveliness()
                .declare_token(key.as_str())
                .await
                .expect("declare_token"),
        );
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let alive = watcher
        .liveliness()
        .get("cyclomon/@daemon/**")
        .timeout(QUIET)
        .await
        .expect("liveliness get");
    let mut keys = Vec::new();
    while let Ok(Ok(r)) = tokio::time::timeout(QUIET + WAIT, alive.recv_async()).await {
        if let Ok(s) = r.result() {
            keys.push(s.key_expr().to_string());
        }
    }
    assert!(
        keys.len() == 1 && keys[0].starts_with("cyclomon/@daemon/default/"),
        "liveliness tokens seen by an observer: {keys:?} (only the daemon's, \
         cyclomon/@daemon/default/{{zid}})"
    );

    // --- acknowledgements: operators only -------------------------------------------------
    for (who, s) in [("observer", &observer), ("sensor-drive1", &sensor1)] {
        let name = format!("{who}-put");
        s.put("cyclomon/drive1/alarm/ack", ack(&name, &raised.indicator))
            .encoding(protobuf_encoding(names::ACKNOWLEDGEMENT))
            .await
            .expect("put");
        let replies = get_all(
            s,
            "cyclomon/drive1/alarm/ack",
            Some(ack(&format!("{who}-query"), &raised.indicator)),
            QUIET,
        )
        .await;
        assert!(
            replies.is_empty(),
            "{who}'s acknowledgement query was answered: {replies:?}"
        );
    }
    let replies = get_all(
        &operator,
        "cyclomon/drive1/alarm/ack",
        Some(ack("operator-query", &raised.indicator)),
        WAIT,
    )
    .await;
    let results: Vec<AcknowledgementResult> = replies
        .iter()
        .filter_map(|(_, p)| AcknowledgementResult::decode(p.as_slice()).ok())
        .collect();
    assert!(
        replies.len() == 1 && results.len() == 1,
        "the operator's acknowledgement must get the daemon's answer only, got {:?}",
        replies
            .iter()
            .map(|(k, p)| (k, String::from_utf8_lossy(p)))
            .collect::<Vec<_>>()
    );
    // The daemon took it (no error). Whether it clears a latch depends on the live level
    // (an acknowledgement clears only a latch above it), which is not this test's matter.
    assert!(
        results[0].error.is_empty(),
        "the daemon refused the operator's acknowledgement: {:?}",
        results[0]
    );
    operator
        .put(
            "cyclomon/drive1/alarm/ack",
            ack("operator-put", &raised.indicator),
        )
        .encoding(protobuf_encoding(names::ACKNOWLEDGEMENT))
        .await
        .expect("put");
    let logged = wait_until(WAIT, Duration::from_millis(100), || {
        site.log("daemon").contains("operator-put").then_some(())
    });
    assert!(
        logged.is_some(),
        "the operator's acknowledgement put was not logged by the daemon"
    );
    let log = site.log("daemon");
    assert!(
        log.contains("operator-query"),
        "the daemon logs the operator's acknowledgement query"
    );
    for who in [
        "observer-put",
        "observer-query",
        "sensor-drive1-put",
        "sensor-drive1-query",
    ] {
        assert!(
            !log.contains(who),
            "an acknowledgement by {who} reached the daemon:\n{log}"
        );
    }

    // --- a name the router does not know gets nothing --------------------------------------
    let stranger = match variant {
        // Not in the password file: the router refuses the session.
        Variant::Password => {
            let config = zenoh::Config::from_file(site.client_file("stranger")).expect("config");
            let opened = tokio::time::timeout(WAIT, zenoh::open(config)).await;
            assert!(
                matches!(opened, Ok(Err(_))),
                "a user missing from the password file got a session"
            );
            None
        }
        // A valid certificate with an unknown CN: connected, but no rule allows it anything.
        Variant::MutualTls => Some(site.open("stranger").await),
    };
    if let Some(s) = &stranger {
        let replies = get_all(s, "cyclomon/drive1/status", None, QUIET).await;
        assert!(
            replies.is_empty(),
            "a client with an unknown CN got a status reply"
        );
        let replies = get_all(&watcher, "cyclomon/drive1/status", None, WAIT).await;
        assert_eq!(replies.len(), 1, "the observer's control query after it");
    }

    // The simulator ends, the daemon stops on SIGTERM with exit 0.
    drop(rivals);
    drop(tokens);
    for s in [&sensor1, &sensor2, &observer, &watcher, &operator] {
        close(s).await;
    }
    if let Some(s) = &stranger {
        close(s).await;
    }
    let daemon = &mut site.procs[1];
    daemon.signal("TERM");
    let st = daemon.wait_for(Duration::from_secs(15));
    assert_eq!(
        st.and_then(|s| s.code()),
        Some(0),
        "the daemon's exit after SIGTERM:\n{}",
        site.tail("daemon")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_password_site_config_gives_each_role_exactly_its_rights() {
    let _one_at_a_time = SERIAL.lock().await;
    site_enforces_every_role(Variant::Password).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_mutual_tls_site_config_gives_each_role_exactly_its_rights() {
    let _one_at_a_time = SERIAL.lock().await;
    site_enforces_every_role(Variant::MutualTls).await;
}

/// Both router files have the same rules and policies; only the subjects differ.
#[test]
fn both_router_files_have_the_same_rules() {
    let read = |f: &str| zenoh::Config::from_file(repo(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    let (a, b) = (
        read("deploy/zenoh/zenohd.json5"),
        read("deploy/zenoh/zenohd-tls.json5"),
    );
    for key in [
        "access_control/rules",
        "access_control/policies",
        "access_control/default_permission",
    ] {
        assert_eq!(
            a.get_json(key).expect(key),
            b.get_json(key).expect(key),
            "{key} differ between zenohd.json5 and zenohd-tls.json5"
        );
    }
}
