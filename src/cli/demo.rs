//! `cyclomon demo`: the daemon and the simulator in one process, on the embedded default
//! configuration (machine `drive1`, an FCA 25 G29 at 4 Hz and 20 N·m, one accelerometer
//! and an encoder). The drive runs healthy, then a fault appears (`--fault`, default a
//! housing pin, after `--fault-after` seconds of machine time); the alarms are printed as
//! they are published (readable lines, or JSON lines with `--json`). The simulated sensor
//! batches go through the daemon's own Zenoh session, so they take the same path as a real
//! sensor's: subscriber → checks → queue → worker. The session listens on
//! `tcp/127.0.0.1:7447` and metrics are served on `127.0.0.1:9464`, so a second terminal
//! can run `cyclomon watch` or `cyclomon status`, or scrape `/metrics`.
//!
//! `--seconds S` is machine time: the simulator publishes S seconds of data (at `--rate X`
//! that takes S/X seconds), then the daemon finishes what is queued and the demo exits.

use std::ops::Bound::{Excluded, Included, Unbounded};
use std::time::Duration;

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::FaultKind;
use cyclomon::error::CliError;
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{FaultSpec, SimConfig, Simulator};
use cyclomon::service::daemon::{Daemon, DaemonOptions};
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::AlarmJson;
use cyclomon::service::source::{self, Rate, SimSource, StreamConfig, ZenohSink};
use cyclomon::service::{config, logging, session};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Machine time to simulate [s]; without it the demo runs until interrupted.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        value_parser = super::flags::real(Excluded(0.0), Included(1e6))
    )]
    seconds: Option<f64>,
    /// Machine time at which the fault appears [s].
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        default_value_t = 120.0,
        value_parser = super::flags::real(Included(0.0), Unbounded)
    )]
    fault_after: f64,
    /// The fault: housing_pin, disc_lobe, output_roller, or none.
    #[arg(long, value_name = "KIND", default_value = "housing_pin")]
    fault: String,
    /// The damaged part: the pin, lobe or roller number (1 to the drive's count of them,
    /// counted as in docs/localisation.md); the alarm names it when located.
    #[arg(long, value_name = "N", default_value_t = 1)]
    position: u32,
    /// Impact force of the fault as a fraction of the reference force (see `simulate`).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "X",
        default_value_t = 20.0,
        value_parser = super::flags::real(Included(0.0), Included(1e6))
    )]
    severity: f64,
    /// Pace: machine seconds per wall-clock second (`max`: as fast as possible; the
    /// analysis may then fall behind and drop batches, which are counted).
    #[arg(
        long,
        value_name = "X",
        default_value = "10",
        allow_negative_numbers = true
    )]
    rate: String,
    /// Input-shaft speed [Hz].
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "HZ",
        default_value_t = 4.0,
        value_parser = super::flags::finite()
    )]
    speed_hz: f64,
    /// Signal-to-noise ratio of the accelerometer [dB].
    #[arg(
        long,
        value_name = "DB",
        default_value_t = 20.0,
        allow_negative_numbers = true,
        value_parser = super::flags::finite()
    )]
    snr_db: f64,
    /// Noise seed.
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    seed: u64,
    /// Print alarms as JSON lines (the keys of docs/reference.md §6).
    #[arg(long)]
    json: bool,
    /// Also log the daemon's info messages (calibrations, blocks) on stderr.
    #[arg(long)]
    verbose: bool,
}

const FS: f64 = 25_600.0;

fn fault_kind(s: &str) -> Result<Option<FaultKind>, CliError> {
    if s == "none" {
        return Ok(None);
    }
    FaultKind::ALL
        .into_iter()
        .find(|k| k.as_str() == s)
        .map(Some)
        .ok_or_else(|| {
            CliError::usage(format!(
                "--fault {s}: allowed housing_pin, disc_lobe, output_roller, none"
            ))
        })
}

pub fn run(args: Args) -> Result<(), CliError> {
    let fault = fault_kind(&args.fault)?;
    let rate: Rate = args
        .rate
        .parse()
        .map_err(|e| CliError::usage(format!("--rate {}: {e}", args.rate)))?;
    let settings = config::load(None)?;
    let Some(machine) = settings.machines.first().cloned() else {
        return Err(CliError::usage("the configuration has no machine"));
    };
    if !(args.speed_hz.is_finite()
        && args.speed_hz >= machine.speed_min_hz
        && args.speed_hz <= machine.speed_max_hz)
    {
        return Err(CliError::usage(format!(
            "--speed-hz {}: allowed {} to {} Hz (the machine's monitored window)",
            args.speed_hz, machine.speed_min_hz, machine.speed_max_hz
        )));
    }
    let filter = if args.verbose {
        "info,zenoh=warn"
    } else {
        "warn,zenoh=error"
    };
    logging::init(filter, false);
    let drive = DriveGeometry::fca25g29();
    if let Some(kind) = fault {
        let parts = drive.part_count(kind);
        if !(1..=parts).contains(&args.position) {
            return Err(CliError::usage(format!(
                "--position {}: allowed 1 to {parts} (the {}'s {} {}s)",
                args.position,
                drive.name,
                parts,
                FaultSpec::position_key(kind)
            )));
        }
    }
    let faults = fault
        .map(|kind| FaultSpec {
            kind,
            discs: 1,
            severity: args.severity,
            onset_s: args.fault_after,
            position: args.position,
        })
        .into_iter()
        .collect();
    let torque = machine.torque.initial_nm();
    let cfg = SimConfig {
        fs_hz: FS,
        // The noise level is set on the healthy part (at most the first 20 s).
        samples: ((args.fault_after.clamp(1.0, 20.0)) * FS) as u64,
        profile: MotionProfile::Constant {
            speed_hz: args.speed_hz,
        },
        torque_nm: torque,
        faults,
        snr_db: Some(args.snr_db),
        seed: args.seed,
        ..SimConfig::table2()
    };
    // The demo's drive has been running: the stream starts in the structure's steady
    // state, not with the resonance's free decay of a drive started at rest.
    let sim = Simulator::new_running(&drive, &cfg).map_err(|e| {
        CliError::usage(format!("simulator: {} = {}: {}", e.key, e.value, e.allowed))
    })?;
    let limit = args.seconds.map(|s| (s * FS).round() as u64);
    let stream = StreamConfig {
        topics: Topics::new(settings.zenoh.prefix.clone()),
        machine: machine.id.clone(),
        accel_channels: machine.accel_channels.iter().take(1).cloned().collect(),
        sensor_prefix: "demo".into(),
        batch_s: 0.1,
        rate,
        start_ns: cyclomon::service::clock::now_ns(),
        behind_clock: true,
        torque: false,
    };
    let json = args.json;
    let rt = session::runtime()?;
    rt.block_on(async move {
        let daemon = Daemon::start(settings.clone(), DaemonOptions::default()).await?;
        let mut alarms = daemon.subscribe_alarms();
        let printer = tokio::spawn(async move {
            // indicator → (level, suspects) as last announced, the parts the rises
            // located, and the count.
            let mut last: std::collections::BTreeMap<String, (String, Vec<String>)> =
                std::collections::BTreeMap::new();
            let mut located: Vec<String> = Vec::new();
            let mut count = 0u64;
            loop {
                match alarms.recv().await {
                    Ok(a) => {
                        count += 1;
                        let level = cyclomon::service::proto::Level::try_from(a.level)
                            .map_or("unspecified", |l| l.name())
                            .to_string();
                        last.insert(a.indicator.clone(), (level, a.suspects.clone()));
                        for l in &a.locations {
                            let part = format!("{} {}", l.family, l.index);
                            if !located.contains(&part) {
                                located.push(part);
                            }
                        }
                        let line = if json {
                            serde_json::to_string(&AlarmJson::from(&a)).unwrap_or_default()
                        } else {
                            a.display_line()
                        };
                        if super::emit(&format!("{line}\n")).is_err() {
                            break;
                        }
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                        eprintln!("cyclomon demo: {n} alarms not printed (the terminal is slow)");
                    }
                    Err(_) => break,
                }
            }
            (count, last, located)
        });
        let metrics = daemon
            .metrics_addr()
            .map_or_else(|| "off".to_string(), |a| format!("http://{a}/metrics"));
        eprintln!(
            "cyclomon demo: machine {} ({}) at {} Hz, {torque} N·m, SNR {} dB; {}; pace {}; \
             Zenoh on {}; metrics {metrics}. Another terminal: cyclomon watch",
            machine.id,
            drive.name,
            args.speed_hz,
            args.snr_db,
            match fault {
                Some(k) => format!(
                    "{} fault at {} {} (severity {}) from {} s",
                    k.as_str(),
                    FaultSpec::position_key(k),
                    args.position,
                    args.severity,
                    args.fault_after
                ),
                None => "no fault".into(),
            },
            args.rate,
            settings.zenoh.listen.join(", "),
        );
        let session = daemon.session().clone();
        let publish = async {
            let mut sink = ZenohSink { session: &session };
            let stop = async {
                let _ = tokio::signal::ctrl_c().await;
            };
            source::publish(
                &mut sink,
                &stream,
                Box::new(SimSource::new(sim, limit)),
                stop,
            )
            .await
        };
        let published = tokio::sync::Mutex::new(None);
        let done = async {
            let r = publish.await;
            *published.lock().await = Some(r);
        };
        let result =
            super::daemon_loop::serve_until(daemon, None, Duration::from_secs(10), done).await;
        if let Ok(Ok((count, last, located))) =
            tokio::time::timeout(Duration::from_secs(2), printer).await
        {
            let raised: Vec<String> = last
                .iter()
                .filter(|(_, (l, _))| l == "alert" || l == "danger" || l == "not_ok")
                .map(|(i, (l, _))| format!("{i} {l}"))
                .collect();
            let mut suspects: Vec<String> = Vec::new();
            for (l, s) in last.values() {
                if l == "alert" || l == "danger" {
                    for x in s {
                        if !suspects.contains(x) {
                            suspects.push(x.clone());
                        }
                    }
                }
            }
            eprintln!(
                "cyclomon demo: {count} alarm(s); at the end: {}{}{}",
                if raised.is_empty() {
                    "every indicator ok".to_string()
                } else {
                    raised.join(", ")
                },
                if suspects.is_empty() {
                    String::new()
                } else {
                    format!("; suspects: {}", suspects.join(", "))
                },
                if located.is_empty() {
                    String::new()
                } else {
                    format!("; located: {}", located.join(", "))
                }
            );
        }
        if let Some(Err(e)) = published.into_inner() {
            return Err(CliError::runtime(format!("publishing the simulation: {e}")));
        }
        result
    })
}
