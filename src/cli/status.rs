//! `cyclomon status [--machine ID] [--connect EP]`: queries `{prefix}/{machine|*}/status`
//! and prints every reply (readable, or JSON lines with `--json`). When nobody answers
//! within `--timeout-s`, it says so and exits 1.

use std::ops::Bound::{Excluded, Included};
use std::time::{Duration, Instant};

use cyclomon::error::CliError;
use cyclomon::service::codec::decode_status;
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Level, Status, StatusJson, format_time_ns};
use cyclomon::service::{logging, session};
use zenoh::query::QueryTarget;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Only this machine (default: every machine of every daemon that answers).
    #[arg(long, value_name = "ID")]
    machine: Option<String>,
    /// Print JSON lines instead of readable text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    zenoh: super::ZenohArgs,
    /// How long to wait for an answer [s].
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        default_value_t = 3.0,
        value_parser = super::flags::real(Excluded(0.0), Included(3600.0))
    )]
    timeout_s: f64,
    /// Log as JSON lines.
    #[arg(long)]
    log_json: bool,
}

pub fn run(args: Args) -> Result<(), CliError> {
    // Zenoh warns about its own start-up conditions; a client only needs errors from it.
    logging::init("warn,zenoh=error", args.log_json);
    let machine = super::machine_selector(args.machine.as_deref())?;
    let key = Topics::new(args.zenoh.prefix.clone()).status(machine);
    let config = args.zenoh.client_config()?;
    let timeout = Duration::from_secs_f64(args.timeout_s);
    let rt = session::runtime()?;
    let mut statuses = rt.block_on(async {
        let session = session::open(config).await?;
        // The connection and the queryables' declarations arrive shortly after `open`:
        // ask again in short rounds until someone answers or the time is up.
        let deadline = Instant::now() + timeout;
        let mut statuses: Vec<Status> = Vec::new();
        while statuses.is_empty() && Instant::now() < deadline {
            let round = deadline
                .saturating_duration_since(Instant::now())
                .min(Duration::from_millis(500));
            let started = Instant::now();
            let replies = session
                .get(key.as_str())
                .target(QueryTarget::All)
                .timeout(round)
                .await
                .map_err(|e| CliError::runtime(format!("cannot query {key}: {e}")))?;
            while let Ok(reply) = replies.recv_async().await {
                match reply.result() {
                    Ok(sample) => {
                        let enc = sample.encoding().to_string();
                        match decode_status(&enc, &sample.payload().to_bytes()) {
                            Ok(s) => statuses.push(s),
                            Err(e) => eprintln!(
                                "cyclomon status: skipped a reply from {}: {e}",
                                sample.key_expr()
                            ),
                        }
                    }
                    Err(err) => eprintln!(
                        "cyclomon status: error reply: {}",
                        err.payload()
                            .try_to_string()
                            .unwrap_or_else(|e| e.to_string().into())
                    ),
                }
            }
            if statuses.is_empty() {
                // Do not spin when the round ended early (no route yet).
                let spent = started.elapsed();
                if spent < round {
                    tokio::time::sleep((round - spent).min(Duration::from_millis(100))).await;
                }
            }
        }
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
        Ok::<_, CliError>(statuses)
    })?;
    if statuses.is_empty() {
        return Err(CliError::runtime(format!(
            "no daemon answered {key} within {} s: is `cyclomon run` or `cyclomon demo` running and reachable at {}? (set --connect ENDPOINT)",
            args.timeout_s, args.zenoh.connect
        )));
    }
    statuses.sort_by(|a, b| a.machine.cmp(&b.machine));
    let mut text = String::new();
    for s in &statuses {
        if args.json {
            let line = serde_json::to_string(&StatusJson::from(s))
                .map_err(|e| CliError::runtime(format!("cannot write JSON: {e}")))?;
            text.push_str(&line);
            text.push('\n');
        } else {
            print_status(&mut text, s);
        }
    }
    // Through emit: a closed pipe (`| head -3`) ends quietly.
    super::emit(&text)
}

fn level_name(v: i32) -> &'static str {
    Level::try_from(v).unwrap_or(Level::Unspecified).name()
}

/// Appends the lines of one machine's status to `text`.
fn print_status(text: &mut String, s: &Status) {
    use std::fmt::Write as _;
    let reason = if s.reason.is_empty() {
        String::new()
    } else {
        format!(" ({})", s.reason)
    };
    let _ = writeln!(
        text,
        "{} [{} {}] level {}{reason}; speed {:.3} Hz, torque {:.1} N·m, point {}, {} blocks, last block {}, calibration {}",
        s.machine,
        s.instance,
        s.version,
        level_name(s.level),
        s.speed_hz,
        s.torque_nm,
        s.operating_point,
        s.blocks_processed,
        format_time_ns(s.last_block_end_ns),
        s.calibration_id,
    );
    for i in &s.indicators {
        let _ = writeln!(
            text,
            "  {:<16} order {:>9.4}  {:<8} value {:.4e}  alert {:.4e}  danger {:.4e}{}",
            i.indicator,
            i.order,
            level_name(i.level),
            i.value,
            i.alert,
            i.danger,
            if i.latched { "  latched" } else { "" }
        );
    }
}
