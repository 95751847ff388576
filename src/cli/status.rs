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

/// A number for the readable status, `-` where there is none (NaN before the first block,
/// a limit of 0 where nothing was calibrated).
fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.4e}")
    } else {
        "-".into()
    }
}

fn limit(v: f64) -> String {
    if v.is_finite() && v > 0.0 {
        format!("{v:.4e}")
    } else {
        "-".into()
    }
}

/// Appends the lines of one machine's status to `text`: the machine, its last block (or
/// that there is none yet), each indicator with the level it holds (also while the machine
/// is `not_ok`), and what ingest did with each stream.
fn print_status(text: &mut String, s: &Status) {
    use std::fmt::Write as _;
    let reason = if s.reason.is_empty() {
        String::new()
    } else {
        format!(" ({})", s.reason)
    };
    let calibration = if s.calibration_id.is_empty() {
        "none yet"
    } else {
        &s.calibration_id
    };
    let block = if s.blocks_processed == 0 {
        "no block analysed yet".to_string()
    } else {
        let torque = if s.torque_nm.is_finite() {
            format!("{:.1} N·m", s.torque_nm)
        } else {
            "-".into()
        };
        format!(
            "speed {:.3} Hz, torque {torque}, point {}, {} blocks, last block {}",
            s.speed_hz,
            s.operating_point,
            s.blocks_processed,
            format_time_ns(s.last_block_end_ns)
        )
    };
    let _ = writeln!(
        text,
        "{} [{} {}] level {}{reason}; {block}; calibration {calibration}",
        s.machine,
        s.instance,
        s.version,
        level_name(s.level),
    );
    for i in &s.indicators {
        let shown = level_name(i.level);
        let held = level_name(i.held_level);
        let level = if i.held_level != Level::Unspecified as i32 && i.held_level != i.level {
            format!("{shown} (holds {held})")
        } else {
            shown.to_string()
        };
        let _ = writeln!(
            text,
            "  {:<16} order {:>9.4}  {:<8} value {}  alert {}  danger {}{}",
            i.indicator,
            i.order,
            level,
            num(i.value),
            limit(i.alert),
            limit(i.danger),
            if i.latched { "  latched" } else { "" }
        );
    }
    for st in &s.streams {
        let last = if st.batches_rejected > 0 {
            format!(
                "; last rejected {} ({}): {}",
                format_time_ns(st.last_reject_ns),
                st.last_reject_reason,
                st.last_reject_detail
            )
        } else {
            String::new()
        };
        let _ = writeln!(
            text,
            "  stream {:<8} {} accepted, {} rejected, {} dropped{last}",
            st.stream, st.batches_accepted, st.batches_rejected, st.batches_dropped
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cyclomon::service::proto::{IndicatorStatus, StreamStatus};

    fn status() -> Status {
        Status {
            machine: "drive1".into(),
            instance: "default".into(),
            version: "0.1.0".into(),
            level: Level::Ok as i32,
            speed_hz: f64::NAN,
            torque_nm: f64::NAN,
            indicators: vec![IndicatorStatus {
                indicator: "mesh_1".into(),
                order: 30.0,
                level: Level::Ok as i32,
                held_level: Level::Ok as i32,
                value: f64::NAN,
                ..Default::default()
            }],
            ..Default::default()
        }
    }

    #[test]
    fn before_the_first_block_it_says_so_without_nan_or_1970() {
        let mut text = String::new();
        print_status(&mut text, &status());
        assert!(text.contains("no block analysed yet"), "{text}");
        assert!(text.contains("calibration none yet"), "{text}");
        for absent in ["NaN", "1970", "0.0000e0"] {
            assert!(!text.contains(absent), "{absent} in {text}");
        }
    }

    #[test]
    fn a_not_ok_machine_still_shows_the_levels_its_indicators_hold() {
        let mut s = status();
        s.level = Level::NotOk as i32;
        s.reason = "encoder_stalled".into();
        s.blocks_processed = 12;
        s.speed_hz = 4.0;
        s.indicators[0].level = Level::NotOk as i32;
        s.indicators[0].held_level = Level::Alert as i32;
        s.indicators[0].latched = true;
        s.streams = vec![StreamStatus {
            stream: "accel".into(),
            batches_accepted: 10,
            batches_rejected: 2,
            last_reject_reason: "sequence_back".into(),
            last_reject_detail: "sequence 3 after 9".into(),
            ..Default::default()
        }];
        let mut text = String::new();
        print_status(&mut text, &s);
        assert!(text.contains("level not_ok (encoder_stalled)"), "{text}");
        assert!(text.contains("not_ok (holds alert)"), "{text}");
        assert!(text.contains("latched"), "{text}");
        assert!(
            text.contains("stream accel    10 accepted, 2 rejected, 0 dropped; last rejected"),
            "{text}"
        );
        assert!(text.contains("sequence_back"), "{text}");
    }
}
