//! `cyclomon ack --machine ID [--indicator NAME] --operator NAME [--note TEXT]`: the
//! operator's acknowledgement of one machine's latched alarms, as a query to
//! `{prefix}/{machine}/alarm/ack`; prints what the daemon cleared (or why it refused).
//! `cyclomon history --machine ID [--json]`: the machine's alarm history (the
//! `alarm/history` queryable), oldest first, acknowledgements included. Each reply is judged
//! as `status` judges its replies (issue 13.3, [`LiveDaemons::judge`]): the daemon it names
//! (its alarms' `instance` and `daemon_zid`) must hold a live token and be the session that
//! replied; a reply that is not a live daemon's is not printed and named on stderr, and so
//! are two origins answering for the machine (the first believed one is printed; exit 3).
//!
//! Exit codes: 0 done; 64 a bad flag; 65 the daemon refused the acknowledgement (its
//! reason printed); 1 no daemon answered; 3 (history) a reply not from a live daemon, or
//! replies from more than one.

use std::ops::Bound::{Excluded, Included};
use std::time::Duration;

use cyclomon::error::{CliError, ExitCode};
use cyclomon::service::codec::{decode_history, decode_protobuf, protobuf_encoding};
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{
    Acknowledgement, AcknowledgementResult, AlarmHistory, AlarmJson, names,
};
use cyclomon::service::trust::{LiveDaemons, Verdict};
use cyclomon::service::{clock, logging, probe, session};
use prost::Message;

#[derive(Debug, clap::Args)]
pub struct AckArgs {
    /// The machine whose latched alarms are acknowledged (exactly one).
    #[arg(long, value_name = "ID")]
    machine: String,
    /// Only this indicator (default: every latched indicator of the machine).
    #[arg(long, value_name = "NAME")]
    indicator: Option<String>,
    /// Who acknowledges (logged, published with the acknowledgement, kept in the history).
    #[arg(long, value_name = "NAME")]
    operator: String,
    /// Free text, logged by the daemon.
    #[arg(long, value_name = "TEXT", default_value = "")]
    note: String,
    #[command(flatten)]
    zenoh: super::ZenohArgs,
    /// How long to wait for the daemon's answer [s].
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        default_value_t = 5.0,
        value_parser = super::flags::real(Excluded(0.0), Included(3600.0))
    )]
    timeout_s: f64,
}

#[derive(Debug, clap::Args)]
pub struct HistoryArgs {
    /// The machine whose alarm history is read.
    #[arg(long, value_name = "ID")]
    machine: String,
    /// Print JSON lines (the alarm objects of `watch --json`) instead of readable lines.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    zenoh: super::ZenohArgs,
    /// How long to wait for the daemon's answer [s].
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        default_value_t = 3.0,
        value_parser = super::flags::real(Excluded(0.0), Included(3600.0))
    )]
    timeout_s: f64,
}

/// Longest single query round of `ack` and `history`.
const ASK_ROUND: Duration = Duration::from_secs(2);

/// One machine id, checked (no wildcard: `*` is refused like any other bad id).
fn one_machine(m: &str) -> Result<&str, CliError> {
    super::machine_selector(Some(m))
}

pub fn run_ack(args: AckArgs) -> Result<(), CliError> {
    logging::init("warn,zenoh=error", false);
    let machine = one_machine(&args.machine)?;
    if args.operator.trim().is_empty() {
        return Err(CliError::usage(
            "--operator \"\": name who acknowledges (the daemon refuses an acknowledgement without one)",
        ));
    }
    if let Some(i) = &args.indicator {
        if i.is_empty() {
            return Err(CliError::usage(
                "--indicator \"\": name an indicator, or leave the flag out to acknowledge every latched one",
            ));
        }
    }
    let key = Topics::new(args.zenoh.prefix.clone()).alarm_ack(machine);
    let ack = Acknowledgement {
        machine: machine.to_string(),
        indicator: args.indicator.clone().unwrap_or_default(),
        operator: args.operator.clone(),
        note: args.note.clone(),
        time_ns: clock::now_ns(),
    };
    let config = args.zenoh.client_config()?;
    let wait = Duration::from_secs_f64(args.timeout_s);
    let rt = session::runtime()?;
    let replies = rt.block_on(async {
        let session = session::open(config).await?;
        // Let the route to the daemon's queryable settle before the one query.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let payload = (
            ack.encode_to_vec(),
            protobuf_encoding(names::ACKNOWLEDGEMENT),
        );
        let r = probe::query(&session, &key, Some(payload), wait, ASK_ROUND)
            .await
            .map_err(CliError::runtime);
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
        r
    })?;
    let mut results = Vec::new();
    for r in replies {
        match r {
            Ok((enc, bytes)) => {
                match decode_protobuf::<AcknowledgementResult>(
                    &enc,
                    names::ACKNOWLEDGEMENT_RESULT,
                    &bytes,
                ) {
                    Ok(a) => results.push(a),
                    Err(e) => eprintln!("cyclomon ack: skipped a reply: {e}"),
                }
            }
            Err(e) => eprintln!("cyclomon ack: an error reply: {e}"),
        }
    }
    let Some(first) = results.first() else {
        return Err(CliError::runtime(format!(
            "no daemon answered the acknowledgement on {key} within {} s: is the daemon running, \
             does it know machine \"{machine}\", and may this session query the ack key? \
             (`cyclomon status --machine {machine}`)",
            args.timeout_s
        )));
    };
    if results.len() > 1 {
        eprintln!(
            "cyclomon ack: {} replies to one acknowledgement (more than one daemon answers for \"{machine}\"?)",
            results.len()
        );
    }
    if !first.error.is_empty() {
        return Err(CliError::data(format!(
            "the daemon refused the acknowledgement: {}",
            first.error
        )));
    }
    let cleared = if first.cleared.is_empty() {
        "nothing was latched".to_string()
    } else {
        format!("cleared {}", first.cleared.join(", "))
    };
    super::emit(&format!(
        "{machine}: acknowledged by {}: {cleared}\n",
        args.operator
    ))
}

pub fn run_history(args: HistoryArgs) -> Result<(), CliError> {
    logging::init("warn,zenoh=error", false);
    let machine = one_machine(&args.machine)?;
    let topics = Topics::new(args.zenoh.prefix.clone());
    let key = topics.alarm_history(machine);
    let config = args.zenoh.client_config()?;
    let wait = Duration::from_secs_f64(args.timeout_s);
    let rt = session::runtime()?;
    let (replies, live) = rt.block_on(async {
        let session = session::open(config).await?;
        let r = probe::query_sourced(&session, &key, None, wait, ASK_ROUND)
            .await
            .map_err(CliError::runtime);
        // Whom to believe: the live tokens (the daemon's is there by now if it answered).
        let live = probe::live_daemons(&session, &topics, Duration::from_secs(1)).await;
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
        r.map(|r| (r, live))
    })?;
    let mut histories: Vec<(AlarmHistory, Option<String>)> = Vec::new();
    for r in replies {
        match r.reply {
            Ok((enc, bytes)) => match decode_history(&enc, &bytes) {
                Ok(h) => histories.push((h, r.replier)),
                Err(e) => eprintln!("cyclomon history: skipped a reply: {e}"),
            },
            Err(e) => eprintln!("cyclomon history: an error reply: {e}"),
        }
    }
    let answered = !histories.is_empty();
    let (believed, conflict) = judge_histories(&live, histories);
    let Some((h, _)) = believed.first() else {
        if answered {
            return Err(CliError {
                code: ExitCode::Conflict,
                message: format!("no reply to {key} came from a live daemon (each named above)"),
            });
        }
        return Err(CliError::runtime(format!(
            "no daemon answered {key} within {} s: is the daemon running and does it know machine \"{machine}\"? \
             (`cyclomon status`)",
            args.timeout_s
        )));
    };
    if believed.len() > 1 {
        eprintln!(
            "cyclomon history: {} live daemons answered for \"{machine}\" ({}); printing the first",
            believed.len(),
            believed
                .iter()
                .map(|(_, who)| who.as_str())
                .collect::<Vec<_>>()
                .join("; ")
        );
    }
    let mut text = String::new();
    for a in &h.alarms {
        if args.json {
            let line = serde_json::to_string(&AlarmJson::from(a))
                .map_err(|e| CliError::runtime(format!("cannot write JSON: {e}")))?;
            text.push_str(&line);
        } else {
            text.push_str(&format!("#{} {}", a.alarm_sequence, a.display_line()));
        }
        text.push('\n');
    }
    super::emit(&text)?;
    if conflict || believed.len() > 1 {
        return Err(CliError {
            code: ExitCode::Conflict,
            message: format!("conflicting answers for machine \"{machine}\": see the notes above"),
        });
    }
    Ok(())
}

/// The history replies a live daemon gave (each with who answered, for a note), and whether
/// any reply was not a live daemon's (named on stderr). A history names its daemon in its
/// alarms (the daemon stamps each with its instance and session); an empty one names none
/// and is taken from a live replier only.
fn judge_histories(
    live: &LiveDaemons,
    histories: Vec<(AlarmHistory, Option<String>)>,
) -> (Vec<(AlarmHistory, String)>, bool) {
    let mut believed: Vec<(AlarmHistory, String)> = Vec::new();
    let mut conflict = false;
    for (h, replier) in histories {
        let (instance, zid) = match h.alarms.first() {
            Some(a) => (a.instance.clone(), a.daemon_zid.clone()),
            None => {
                // Nothing to print from it: believe it only as far as its replier is live.
                let z = replier.clone().unwrap_or_default();
                let inst = live
                    .iter()
                    .find(|d| d.zid.as_deref() == Some(z.as_str()))
                    .map(|d| d.instance.clone())
                    .unwrap_or_default();
                (inst, z)
            }
        };
        let verdict = live.judge(&instance, &zid, replier.as_deref());
        let who = format!(
            "instance \"{instance}\", session {zid}, answered by {}",
            replier.as_deref().unwrap_or("an unknown session")
        );
        match verdict {
            Verdict::NotDaemon(why) => {
                conflict = true;
                eprintln!(
                    "cyclomon history: not printed: a reply ({who}) that is not a live daemon's: {why}"
                );
            }
            Verdict::CannotTell(why) => {
                eprintln!(
                    "cyclomon history: cannot tell whether the reply ({who}) is the daemon's: {why}"
                );
                believed.push((h, who));
            }
            Verdict::Daemon(_) => believed.push((h, who)),
        }
    }
    // The same daemon answering twice (two routes) is one answer.
    believed.dedup_by(|a, b| a.1 == b.1);
    (believed, conflict)
}
