//! `cyclomon status [--machine ID] [--connect EP]`: queries `{prefix}/{machine|*}/status`
//! and prints every reply a live daemon gave (readable, or JSON lines with `--json`). When
//! nobody answers within `--timeout-s`, it says whether any daemon is alive at all (its
//! liveliness token) and exits 1; a `--machine` that no live daemon knows exits 64.
//!
//! Each reply is judged by [`trust`]: its replier's session id against the daemon it names
//! and the live tokens. A reply that is not a live daemon's is not printed but named on
//! stderr; two different origins answering for one machine (two instances, or a rival
//! queryable beside the daemon) are a conflict, named on stderr with both origins and in
//! the JSON line's `conflict`. Either makes the exit code [`EXIT_CONFLICT`] (3), after the
//! daemon's own replies are printed.

use std::collections::BTreeMap;
use std::ops::Bound::{Excluded, Included};
use std::time::Duration;

use cyclomon::error::{CliError, ExitCode};
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Level, Status, StatusJson, format_time_ns};
use cyclomon::service::trust::{self, LiveDaemons, ReplyOrigin, Verdict};
use cyclomon::service::{logging, probe, session};

/// The exit code of replies that are not a live daemon's, or that conflict.
pub const EXIT_CONFLICT: ExitCode = ExitCode::Conflict;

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
    let (answers, live) = rt.block_on(async {
        let session = session::open(config).await?;
        let statuses = probe::statuses_sourced(&session, &key, timeout, |what| {
            eprintln!("cyclomon status: skipped {what}");
        })
        .await
        .map_err(CliError::runtime);
        // Who is alive (their liveliness tokens): whom to believe, or, when nobody
        // answered, whether a daemon is there at all. The tokens come with the connection.
        let live = probe::live_daemons(&session, &topics, Duration::from_millis(1000)).await;
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
        Ok::<_, CliError>((statuses?, live))
    })?;
    let instances = live.instances();
    let judged = judge_replies(&live, answers);
    for w in &judged.warnings {
        eprintln!("cyclomon status: {w}");
    }
    let mut statuses: Vec<&JudgedReply> = judged.shown.iter().collect();
    if statuses.is_empty() && judged.conflicts.is_empty() {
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
            topics.liveliness_all(),
            args.timeout_s,
            args.zenoh.endpoint()
        )));
    }
    statuses.sort_by(|a, b| a.status.machine.cmp(&b.status.machine));
    let mut text = String::new();
    let json_line = |text: &mut String, line: &StatusLine<'_>| {
        serde_json::to_string(line)
            .map(|l| {
                text.push_str(&l);
                text.push('\n');
            })
            .map_err(|e| CliError::runtime(format!("cannot write JSON: {e}")))
    };
    for s in &statuses {
        let conflict = judged.conflicts.get(&s.status.machine);
        if args.json {
            let line = StatusLine {
                status: Some(StatusJson::from(&s.status)),
                machine: None,
                trust: s.origin.trust,
                replier_zid: s.origin.replier_zid.as_deref(),
                conflict,
            };
            json_line(&mut text, &line)?;
        } else {
            print_status(&mut text, &s.status);
            if s.origin.trust != "daemon" {
                text.push_str(&format!("  (cannot tell: {})\n", s.origin.why));
            }
            if conflict.is_some() {
                text.push_str("  CONFLICT: other replies answer for this machine (see stderr)\n");
            }
        }
    }
    // A machine that only replies not from a live daemon answered: the JSON still says so.
    if args.json {
        for (machine, origins) in &judged.conflicts {
            if !statuses.iter().any(|s| &s.status.machine == machine) {
                let line = StatusLine {
                    status: None,
                    machine: Some(machine),
                    trust: "not_daemon",
                    replier_zid: None,
                    conflict: Some(origins),
                };
                json_line(&mut text, &line)?;
            }
        }
    }
    // Through emit: a closed pipe (`| head -3`) ends quietly.
    super::emit(&text)?;
    if judged.conflicts.is_empty() {
        Ok(())
    } else {
        let machines: Vec<&str> = judged.conflicts.keys().map(String::as_str).collect();
        Err(CliError {
            code: EXIT_CONFLICT,
            message: format!(
                "replies not from a live daemon, or conflicting replies, for machine(s) {}: \
                 do not trust this answer until the other answering session is found \
                 (docs/deploy.md, \"Whom the clients trust\")",
                machines.join(", ")
            ),
        })
    }
}

/// One line of `status --json`: the status (the keys of docs/reference.md §6) with who
/// answered it and what `status` made of that, and the conflict of its machine, if any.
#[derive(serde::Serialize)]
struct StatusLine<'a> {
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    status: Option<StatusJson>,
    /// Only on a line without a status: the machine the conflict is about.
    #[serde(skip_serializing_if = "Option::is_none")]
    machine: Option<&'a String>,
    /// `daemon` or `cannot_tell` (`not_daemon` on a line without a status).
    trust: &'static str,
    replier_zid: Option<&'a str>,
    /// Every origin that answered for the machine, when more than one did or one was not a
    /// live daemon.
    #[serde(skip_serializing_if = "Option::is_none")]
    conflict: Option<&'a Vec<ReplyOrigin>>,
}

/// A status reply shown, and where it came from.
#[derive(Debug)]
struct JudgedReply {
    status: Status,
    origin: ReplyOrigin,
}

/// What `status` makes of the replies.
#[derive(Debug, Default)]
struct Judged {
    /// The replies of live daemons (or that cannot be told), one per origin and machine.
    shown: Vec<JudgedReply>,
    /// Per machine with a conflict: every origin that answered for it.
    conflicts: BTreeMap<String, Vec<ReplyOrigin>>,
    /// For stderr: replies ignored, origins that cannot be told, conflicts.
    warnings: Vec<String>,
}

/// Judges every reply against the live tokens: shows the believable ones, names the rest,
/// and finds the machines answered by more than one origin or by a session that is not a
/// live daemon.
fn judge_replies(live: &LiveDaemons, answers: Vec<(Status, Option<String>)>) -> Judged {
    let mut by_machine: BTreeMap<String, Vec<(Status, ReplyOrigin, Verdict)>> = BTreeMap::new();
    for (s, replier) in answers {
        let v = live.judge(&s.instance, &s.daemon_zid, replier.as_deref());
        let origin = ReplyOrigin::new(&s.instance, &s.daemon_zid, replier.as_deref(), &v);
        let seen = by_machine.entry(s.machine.clone()).or_default();
        // The same origin answering twice (two routes to one daemon) is one answer.
        if !seen.iter().any(|(_, o, _)| trust::same_origin(o, &origin)) {
            seen.push((s, origin, v));
        }
    }
    let mut out = Judged::default();
    for (machine, replies) in by_machine {
        let untrusted = replies
            .iter()
            .any(|(_, _, v)| matches!(v, Verdict::NotDaemon(_)));
        if replies.len() > 1 || untrusted {
            let origins: Vec<ReplyOrigin> = replies.iter().map(|(_, o, _)| o.clone()).collect();
            let named: Vec<String> = origins.iter().map(ReplyOrigin::describe).collect();
            out.warnings.push(format!(
                "CONFLICT for machine \"{machine}\": {} repl{} from {} origin(s): {}",
                replies.len(),
                if replies.len() == 1 { "y" } else { "ies" },
                origins.len(),
                named.join("; ")
            ));
            out.conflicts.insert(machine.clone(), origins);
        }
        for (status, origin, v) in replies {
            match v {
                Verdict::Daemon(_) => out.shown.push(JudgedReply { status, origin }),
                Verdict::CannotTell(why) => {
                    out.warnings
                        .push(format!("cannot tell who answered for \"{machine}\": {why}"));
                    out.shown.push(JudgedReply { status, origin });
                }
                Verdict::NotDaemon(why) => out.warnings.push(format!(
                    "ignored a reply for \"{machine}\" that is not a live daemon's: {why}"
                )),
            }
        }
    }
    out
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
    if !s.raised_components.is_empty() {
        let _ = writeln!(
            text,
            "  component alarms: {}",
            s.raised_components.join(", ")
        );
    }
    for w in &s.warnings {
        let _ = writeln!(text, "  warning: {w}");
    }
    if let Some(c) = &s.commissioning {
        print_commissioning(text, c);
    }
    if let Some(t) = &s.tacholess {
        print_tacholess(text, t);
    }
    if let Some(l) = &s.localisation {
        print_localisation(text, l);
    }
    if !s.reload_refused.is_empty() {
        let _ = writeln!(
            text,
            "  reload refused (the settings and calibration in force stay): {}",
            s.reload_refused
        );
    }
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
    if let Some(line) = state_line(s.state.as_ref()) {
        let _ = writeln!(text, "  {line}");
    }
}

/// The machine's state file as the status says (`None` from a daemon that does not say):
/// where it is, what the start found, the last write.
fn state_line(st: Option<&cyclomon::service::proto::StateInfo>) -> Option<String> {
    let st = st?;
    if st.start == "not_persisted" || st.file.is_empty() {
        return Some("state not persisted (a restart loses history, latches and sequence)".into());
    }
    let start = match st.start.as_str() {
        "restored" => format!(
            "restored at start: {} alarm(s), {} latched, sequence {}, {} published again",
            st.restored_alarms, st.restored_latched, st.restored_sequence, st.republished
        ),
        "set_aside" => format!(
            "set aside at start ({}), moved to {}: started clean",
            st.set_aside_reason,
            if st.set_aside_to.is_empty() {
                "nowhere (the rename failed)"
            } else {
                &st.set_aside_to
            }
        ),
        "new" => "new at start (no file yet)".to_string(),
        other => format!("start {other}"),
    };
    let write = if !st.last_write_error.is_empty() {
        format!("; LAST WRITE FAILED: {}", st.last_write_error)
    } else if st.last_write_ns > 0 {
        format!("; last written {}", format_time_ns(st.last_write_ns))
    } else {
        "; not written yet".to_string()
    };
    Some(format!("state {}: {start}{write}", st.file))
}

/// A tacholess machine's estimator, one line.
/// The localisation line: the reference's progress, then each family's last outcome.
fn print_localisation(text: &mut String, l: &cyclomon::service::proto::LocalisationStatus) {
    use std::fmt::Write as _;
    let mut line = format!(
        "  localisation: healthy reference {}/{} revolutions, recent window {}",
        l.reference_revolutions, l.reference_needed, l.recent_revolutions
    );
    for f in &l.families {
        let what = match (f.outcome.as_str(), &f.location) {
            ("located", Some(p)) => format!("located at {} {}", p.family, p.index),
            ("not_significant", _) => format!(
                "not significant ({:.1} under its limit {:.1})",
                f.statistic, f.limit
            ),
            _ => format!("not tested: {}", f.reason),
        };
        let _ = write!(line, "; {}: {what}", f.family);
    }
    let _ = writeln!(text, "{line}");
}

fn print_tacholess(text: &mut String, t: &cyclomon::service::proto::TacholessStatus) {
    use std::fmt::Write as _;
    let state = if t.locked {
        format!(
            "locked at {:.4} Hz (± {:.1e} Hz), line SNR {:.1} dB, misfit {:.2} rad",
            t.speed_hz, t.speed_sd_hz, t.line_snr_db, t.overlap_misfit_rad
        )
    } else if t.estimates == 0 {
        "no window estimated yet".to_string()
    } else if t.last_error.is_empty() {
        "waiting for the next window to confirm the angle".to_string()
    } else {
        format!("not locked: {}", t.last_error)
    };
    let _ = writeln!(
        text,
        "  tacholess: order {} near {} Hz ± {:.0} % on {}: {state}; {} windows, {} failed",
        t.ref_order,
        t.speed_hint_hz,
        100.0 * t.speed_tolerance,
        t.channel,
        t.estimates,
        t.failures
    );
}

/// The commissioning lines: state, time and blocks, then one line per bin while learning.
fn print_commissioning(text: &mut String, c: &cyclomon::service::proto::Commissioning) {
    use std::fmt::Write as _;
    let start = if c.start.is_empty() {
        String::new()
    } else {
        format!(", start {}", c.start)
    };
    let note = if c.note.is_empty() {
        String::new()
    } else {
        format!("; note: {}", c.note)
    };
    if c.state == "calibrated" {
        let _ = writeln!(
            text,
            "  commissioning calibrated: judged against the learned calibration {} ({}){start}{note}",
            c.calibration_id, c.calibration_file
        );
        return;
    }
    let _ = writeln!(
        text,
        "  commissioning {}: {:.0} % — {:.3} of {} h with data, {} healthy blocks ({} per bin needed){start}; condition levels are not judged until it is done{note}",
        c.state,
        100.0 * c.progress_ratio,
        c.elapsed_hours,
        c.hours,
        c.blocks,
        c.min_blocks_per_bin,
    );
    for b in &c.bins {
        let _ = writeln!(
            text,
            "    bin {:<14} {:>6} / {} blocks",
            b.bin, b.blocks, b.need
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

    fn live(keys: &[&str]) -> LiveDaemons {
        let topics = Topics::new("cyclomon");
        let mut l = LiveDaemons::default();
        for k in keys {
            l.insert(&topics, k);
        }
        l
    }

    fn from(machine: &str, instance: &str, zid: &str) -> Status {
        Status {
            machine: machine.into(),
            instance: instance.into(),
            daemon_zid: zid.into(),
            ..status()
        }
    }

    #[test]
    fn the_daemons_replies_are_shown_and_a_second_route_is_no_conflict() {
        let l = live(&["cyclomon/@daemon/default/a1"]);
        let j = judge_replies(
            &l,
            vec![
                (from("m1", "default", "a1"), Some("a1".into())),
                (from("m1", "default", "a1"), Some("a1".into())),
                (from("m2", "default", "a1"), Some("a1".into())),
            ],
        );
        assert_eq!(j.shown.len(), 2);
        assert!(j.conflicts.is_empty(), "{:?}", j.conflicts);
        assert!(j.warnings.is_empty(), "{:?}", j.warnings);
    }

    #[test]
    fn a_rival_reply_beside_the_daemons_is_a_conflict_naming_both_and_is_not_shown() {
        let l = live(&["cyclomon/@daemon/default/a1"]);
        // The rival copies the daemon's instance and session id; its replier id betrays it.
        let j = judge_replies(
            &l,
            vec![
                (from("m2", "default", "a1"), Some("ff".into())),
                (from("m2", "default", "a1"), Some("a1".into())),
            ],
        );
        assert_eq!(j.shown.len(), 1);
        assert_eq!(j.shown[0].origin.replier_zid.as_deref(), Some("a1"));
        let c = &j.conflicts["m2"];
        assert_eq!(c.len(), 2);
        let w = j.warnings.join("\n");
        assert!(w.contains("CONFLICT for machine \"m2\""), "{w}");
        assert!(
            w.contains("answered by ff") && w.contains("answered by a1"),
            "{w}"
        );
    }

    #[test]
    fn two_live_instances_answering_for_one_machine_conflict_and_both_show() {
        let l = live(&["cyclomon/@daemon/a/z1", "cyclomon/@daemon/b/z2"]);
        let j = judge_replies(
            &l,
            vec![
                (from("m1", "a", "z1"), Some("z1".into())),
                (from("m1", "b", "z2"), Some("z2".into())),
            ],
        );
        assert_eq!(j.shown.len(), 2);
        assert_eq!(j.conflicts["m1"].len(), 2);
    }

    #[test]
    fn a_lone_reply_not_from_a_live_daemon_is_flagged() {
        let j = judge_replies(
            &live(&[]),
            vec![(from("m1", "default", "a1"), Some("a1".into()))],
        );
        assert!(j.shown.is_empty());
        assert_eq!(j.conflicts["m1"][0].trust, "not_daemon");
    }

    #[test]
    fn the_json_line_carries_trust_replier_and_conflict() {
        let l = live(&["cyclomon/@daemon/default/a1"]);
        let j = judge_replies(
            &l,
            vec![
                (from("m2", "default", "a1"), Some("a1".into())),
                (from("m2", "default", "a1"), Some("ff".into())),
            ],
        );
        let s = &j.shown[0];
        let line = StatusLine {
            status: Some(StatusJson::from(&s.status)),
            machine: None,
            trust: s.origin.trust,
            replier_zid: s.origin.replier_zid.as_deref(),
            conflict: j.conflicts.get("m2"),
        };
        let v: serde_json::Value = serde_json::to_value(&line).expect("json");
        assert_eq!(v["machine"], "m2");
        assert_eq!(v["daemon_zid"], "a1");
        assert_eq!(v["trust"], "daemon");
        assert_eq!(v["replier_zid"], "a1");
        assert_eq!(v["conflict"][1]["replier_zid"], "ff");
        assert_eq!(v["conflict"][1]["trust"], "not_daemon");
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
    fn the_localisation_line_gives_the_reference_and_each_familys_outcome() {
        use cyclomon::service::proto::{FamilyLocation, LocalisationStatus, Location};
        let mut s = status();
        s.localisation = Some(LocalisationStatus {
            reference_revolutions: 348,
            reference_needed: 348,
            recent_revolutions: 522,
            families: vec![
                FamilyLocation {
                    family: "housing_pin".into(),
                    outcome: "located".into(),
                    location: Some(Location {
                        family: "housing_pin".into(),
                        index: 7,
                        ..Default::default()
                    }),
                    ..Default::default()
                },
                FamilyLocation {
                    family: "disc_lobe".into(),
                    outcome: "not_significant".into(),
                    statistic: 3.06,
                    limit: 12.58,
                    ..Default::default()
                },
                FamilyLocation {
                    family: "output_roller".into(),
                    outcome: "not_tested".into(),
                    reason: "too few averages".into(),
                    ..Default::default()
                },
            ],
        });
        let mut text = String::new();
        print_status(&mut text, &s);
        assert!(
            text.contains(
                "  localisation: healthy reference 348/348 revolutions, recent window 522; \
                 housing_pin: located at housing_pin 7; disc_lobe: not significant (3.1 under \
                 its limit 12.6); output_roller: not tested: too few averages"
            ),
            "{text}"
        );
    }

    #[test]
    fn a_learning_machine_shows_its_progress_per_bin_and_a_refused_reload() {
        use cyclomon::service::proto::{Commissioning, LearningBin};
        let mut s = status();
        s.commissioning = Some(Commissioning {
            state: "learning".into(),
            hours: 0.5,
            min_blocks_per_bin: 40,
            elapsed_hours: 0.125,
            progress_ratio: 0.25,
            blocks: 10,
            start: "restored".into(),
            bins: vec![LearningBin {
                bin: "s4.0-t20.0".into(),
                blocks: 10,
                need: 40,
            }],
            ..Default::default()
        });
        s.reload_refused = "machines.drive1.calibration: not a calibration".into();
        let mut text = String::new();
        print_status(&mut text, &s);
        assert!(
            text.contains("commissioning learning: 25 % — 0.125 of 0.5 h with data, 10 healthy blocks (40 per bin needed), start restored"),
            "{text}"
        );
        assert!(
            text.contains("bin s4.0-t20.0         10 / 40 blocks"),
            "{text}"
        );
        assert!(
            text.contains("reload refused (the settings and calibration in force stay): machines.drive1.calibration"),
            "{text}"
        );
        s.commissioning = Some(Commissioning {
            state: "calibrated".into(),
            calibration_id: "drive1-x".into(),
            calibration_file: "/s/drive1.cal.toml".into(),
            ..Default::default()
        });
        let mut text = String::new();
        print_status(&mut text, &s);
        assert!(
            text.contains("commissioning calibrated: judged against the learned calibration drive1-x (/s/drive1.cal.toml)"),
            "{text}"
        );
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

    #[test]
    fn the_text_names_the_state_file_what_the_start_found_and_a_failed_write() {
        use cyclomon::service::proto::StateInfo;
        let mut s = status();
        s.state = Some(StateInfo {
            file: "/var/lib/cyclomon/drive1.state".into(),
            start: "restored".into(),
            restored_alarms: 12,
            restored_latched: 5,
            restored_sequence: 40,
            republished: 1,
            last_write_ns: 1_700_000_000_000_000_000,
            ..Default::default()
        });
        let mut text = String::new();
        print_status(&mut text, &s);
        assert!(
            text.contains(
                "state /var/lib/cyclomon/drive1.state: restored at start: 12 alarm(s), 5 latched, sequence 40, 1 published again; last written"
            ),
            "{text}"
        );
        s.state.as_mut().unwrap().last_write_error = "No space left on device".into();
        let mut text = String::new();
        print_status(&mut text, &s);
        assert!(
            text.contains("LAST WRITE FAILED: No space left on device"),
            "{text}"
        );
        s.state = Some(StateInfo {
            start: "not_persisted".into(),
            ..Default::default()
        });
        let mut text = String::new();
        print_status(&mut text, &s);
        assert!(text.contains("state not persisted"), "{text}");
        s.state = None;
        let mut text = String::new();
        print_status(&mut text, &s);
        assert!(!text.contains("state "), "{text}");
    }
}
