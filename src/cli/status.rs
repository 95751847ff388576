//! `cyclomon status [--machine ID] [--connect EP]`: queries `{prefix}/{machine|*}/status`
//! and prints every reply (readable, or JSON lines with `--json`). When nobody answers
//! within `--timeout-s`, it says whether any daemon is alive at all (its liveliness token)
//! and exits 1; a `--machine` that no live daemon knows exits 64.

use std::ops::Bound::{Excluded, Included};
use std::time::Duration;

use cyclomon::error::CliError;
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Level, Status, StatusJson, format_time_ns};
use cyclomon::service::{logging, probe, session};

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
    let topics = Topics::new(args.zenoh.prefix.clone());
    let (mut statuses, instances) = rt.block_on(async {
        let session = session::open(config).await?;
        let statuses = probe::statuses(&session, &key, timeout, |what| {
            eprintln!("cyclomon status: skipped {what}");
        })
        .await
        .map_err(CliError::runtime);
        // Nobody answered: is a daemon there at all (its liveliness token)?
        let instances = match &statuses {
            Ok(s) if s.is_empty() => {
                probe::alive_instances(&session, &topics, Duration::from_millis(500)).await
            }
            _ => Vec::new(),
        };
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
        Ok::<_, CliError>((statuses?, instances))
    })?;
    if statuses.is_empty() {
        if let (Some(m), false) = (args.machine.as_deref(), instances.is_empty()) {
            return Err(CliError::usage(format!(
                "no daemon answers for machine \"{m}\": the daemon(s) alive ({}) do not know it; \
                 `cyclomon status` without --machine lists the machines they answer for",
                instances.join(", ")
            )));
        }
        if !instances.is_empty() {
            return Err(CliError::runtime(format!(
                "daemon(s) {} are alive but none answered {key} within {} s (still starting, or overloaded?)",
                instances.join(", "),
                args.timeout_s
            )));
        }
        return Err(CliError::runtime(format!(
            "no daemon is alive on this network (no liveliness token under {}) and none answered {key} within {} s: \
             is `cyclomon run` or `cyclomon demo` running and reachable at {}? (set --connect ENDPOINT)",
            topics.liveliness("*"),
            args.timeout_s,
            args.zenoh.connect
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
