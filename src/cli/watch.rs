//! `cyclomon watch [--machine ID] [--json] [--indicators] [--connect EP]`: subscribes to
//! `{prefix}/{machine|*}/alarm` and prints each alarm as it comes: one readable line, or one
//! JSON object per line with `--json` (the keys of docs/reference.md §6). With
//! `--indicators` it follows `{prefix}/{machine|*}/indicators` instead: the daemon's
//! `IndicatorSet` of every block, as a line, or with `--json` the block object of
//! `analyze --json`'s `blocks` plus `"machine"` (docs/reference.md §4), times in seconds
//! from the first sample the daemon received for that machine. Undecodable payloads are
//! reported on stderr and skipped. It follows the daemons' liveliness tokens too and says
//! on stderr when none is alive (after a second) and when one comes or goes.
//!
//! An alarm is printed only if it is a live daemon's ([`trust`]): the instance and session
//! it names hold a live token and its source info says that session sent it. One that
//! cannot be told (no source info; a daemon older than the session id) is printed and
//! flagged: `"trust": "cannot_tell"` in JSON, `[cannot tell]` in the line, the reason on
//! stderr. Any other is not printed, and stderr says which and why. (`--indicators` sets
//! name no daemon and are printed as they come.)

use std::collections::HashMap;
use std::time::Duration;

use cyclomon::error::CliError;
use cyclomon::service::codec::{decode_alarm, decode_protobuf};
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Alarm, AlarmJson, BlockJson, IndicatorSet, names};
use cyclomon::service::trust::{LiveDaemons, Verdict};
use cyclomon::service::{logging, probe, session};
use tokio::time::Instant;

/// How long `watch` waits for a daemon's liveliness token before it says none is alive.
const NO_DAEMON_AFTER: Duration = Duration::from_secs(1);

/// How long `watch` asks for the token an alarm names when it has not seen it yet (the
/// token may still be on its way), and how often at most per named token.
const TOKEN_CHECK: Duration = Duration::from_millis(300);
const TOKEN_RECHECK_EVERY: Duration = Duration::from_secs(2);

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Only this machine's alarms (default: every machine).
    #[arg(long, value_name = "ID")]
    machine: Option<String>,
    /// Print JSON lines instead of readable lines.
    #[arg(long)]
    json: bool,
    /// Print the indicator set of every block instead of the alarms.
    #[arg(long)]
    indicators: bool,
    #[command(flatten)]
    zenoh: super::ZenohArgs,
    /// Exit after this many alarms (or indicator sets) (default: run until interrupted).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "N",
        value_parser = super::flags::int::<u64>(1, u64::MAX)
    )]
    count: Option<u64>,
    /// Log as JSON lines.
    #[arg(long)]
    log_json: bool,
}

pub fn run(args: Args) -> Result<(), CliError> {
    // Zenoh warns about its own start-up conditions; a client only needs errors from it.
    logging::init("warn,zenoh=error", args.log_json);
    let machine = super::machine_selector(args.machine.as_deref())?;
    let topics = Topics::new(args.zenoh.prefix.clone());
    let key = if args.indicators {
        topics.indicators(machine)
    } else {
        topics.alarm(machine)
    };
    let config = args.zenoh.client_config()?;
    let rt = session::runtime()?;
    rt.block_on(async move {
        let session = session::open(config).await?;
        let sub = session
            .declare_subscriber(key.as_str())
            .await
            .map_err(|e| CliError::runtime(format!("cannot subscribe to {key}: {e}")))?;
        eprintln!(
            "cyclomon watch: subscribed to {key} via {}",
            args.zenoh.connect
        );
        // The daemons' liveliness tokens (with the ones already there): say when none is
        // alive, and when one comes or goes, so that silence is never mistaken for health;
        // and whom to believe.
        let token_key = topics.liveliness_all();
        let daemons = session
            .liveliness()
            .declare_subscriber(token_key.as_str())
            .history(true)
            .await
            .map_err(|e| CliError::runtime(format!("cannot follow {token_key}: {e}")))?;
        let mut alive = LiveDaemons::default();
        let mut checked: HashMap<String, Instant> = HashMap::new();
        let first_look = tokio::time::sleep(NO_DAEMON_AFTER);
        tokio::pin!(first_look);
        let mut looked = false;
        let mut seen = 0u64;
        loop {
            tokio::select! {
                () = &mut first_look, if !looked => {
                    looked = true;
                    if alive.is_empty() {
                        eprintln!(
                            "cyclomon watch: no cyclomon daemon is alive on this network (no liveliness \
                             token under {token_key}); waiting for one"
                        );
                    }
                }
                token = daemons.recv_async() => {
                    let Ok(token) = token else { continue };
                    let key = token.key_expr().as_str();
                    match token.kind() {
                        zenoh::sample::SampleKind::Put => {
                            if let Some(d) = alive.insert(&topics, key) {
                                say_alive(&d);
                            }
                        }
                        zenoh::sample::SampleKind::Delete => {
                            if let Some(d) = alive.remove(&topics, key) {
                                eprintln!(
                                    "cyclomon watch: daemon {} has gone (its liveliness token was \
                                     withdrawn); {} daemon(s) alive",
                                    d.instance,
                                    alive.len()
                                );
                            }
                        }
                    }
                }
                sample = sub.recv_async() => {
                    let Ok(sample) = sample else { break };
                    let encoding = sample.encoding().to_string();
                    let bytes = sample.payload().to_bytes();
                    let sender = sample
                        .source_info()
                        .map(|si| si.source_id().zid().to_string());
                    let line = if args.indicators {
                        decode_protobuf::<IndicatorSet>(&encoding, names::INDICATOR_SET, &bytes)
                            .map(|set| Some(indicator_line(&set, args.json)))
                    } else {
                        match decode_alarm(&encoding, &bytes) {
                            Ok(alarm) => {
                                let verdict = judge_alarm(
                                    &session, &topics, &mut alive, &mut checked, &alarm,
                                    sender.as_deref(),
                                )
                                .await;
                                Ok(believed_line(&alarm, &verdict, sample.key_expr().as_str(), args.json))
                            }
                            Err(e) => Err(e),
                        }
                    };
                    match line {
                        Ok(None) => {}
                        Ok(Some(line)) => {
                            super::emit(&format!("{line}\n"))?;
                            seen += 1;
                            if args.count.is_some_and(|n| seen >= n) {
                                break;
                            }
                        }
                        Err(e) => eprintln!(
                            "cyclomon watch: skipped a payload on {}: {e}",
                            sample.key_expr()
                        ),
                    }
                }
                _ = tokio::signal::ctrl_c() => break,
            }
        }
        drop(sub);
        drop(daemons);
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
        Ok::<(), CliError>(())
    })
}

fn say_alive(d: &cyclomon::service::trust::DaemonId) {
    match &d.zid {
        Some(z) => eprintln!(
            "cyclomon watch: daemon {} is alive (session {z})",
            d.instance
        ),
        None => eprintln!(
            "cyclomon watch: daemon {} is alive (its token names no session: a daemon older \
             than this client; its alarms cannot be checked)",
            d.instance
        ),
    }
}

/// What `watch` makes of an alarm that `sender` sent: a claim it has no token for yet is
/// asked for once (bounded, at most every [`TOKEN_RECHECK_EVERY`]), as the token may not
/// have reached this client yet.
async fn judge_alarm(
    session: &zenoh::Session,
    topics: &Topics,
    alive: &mut LiveDaemons,
    checked: &mut HashMap<String, Instant>,
    alarm: &Alarm,
    sender: Option<&str>,
) -> Verdict {
    let verdict = alive.judge(&alarm.instance, &alarm.daemon_zid, sender);
    let claim_unseen = !alarm.daemon_zid.is_empty()
        && !alarm.instance.is_empty()
        && !alive.holds(&alarm.instance, &alarm.daemon_zid);
    if !claim_unseen {
        return verdict;
    }
    let key = topics.liveliness(&alarm.instance, &alarm.daemon_zid);
    let now = Instant::now();
    if checked
        .get(&key)
        .is_some_and(|t| now.duration_since(*t) < TOKEN_RECHECK_EVERY)
    {
        return verdict;
    }
    checked.insert(key.clone(), now);
    let found = probe::tokens_at(session, topics, &key, TOKEN_CHECK).await;
    if found.holds(&alarm.instance, &alarm.daemon_zid) {
        if let Some(d) = alive.insert(topics, &key) {
            say_alive(&d);
        }
        return alive.judge(&alarm.instance, &alarm.daemon_zid, sender);
    }
    verdict
}

/// The line to print for an alarm with its verdict, or `None` (said on stderr) for one that
/// is not a live daemon's.
fn believed_line(alarm: &Alarm, verdict: &Verdict, key: &str, json: bool) -> Option<String> {
    #[derive(serde::Serialize)]
    struct AlarmLine {
        #[serde(flatten)]
        alarm: AlarmJson,
        trust: &'static str,
    }
    match verdict {
        Verdict::NotDaemon(why) => {
            eprintln!(
                "cyclomon watch: dropped an alarm on {key} (machine \"{}\", indicator \"{}\", \
                 level {}) that is not a live daemon's: {why}",
                alarm.machine,
                alarm.indicator,
                cyclomon::service::proto::Level::try_from(alarm.level)
                    .map_or("unspecified", |l| l.name())
            );
            return None;
        }
        Verdict::CannotTell(why) => {
            eprintln!(
                "cyclomon watch: cannot tell whether the alarm on {key} is the daemon's: {why}"
            );
        }
        Verdict::Daemon(_) => {}
    }
    Some(if json {
        serde_json::to_string(&AlarmLine {
            alarm: AlarmJson::from(alarm),
            trust: verdict.name(),
        })
        .unwrap_or_default()
    } else if matches!(verdict, Verdict::CannotTell(_)) {
        format!("{} [cannot tell]", alarm.display_line())
    } else {
        alarm.display_line()
    })
}

/// One indicator set as a line: JSON (the block of `analyze --json`, with the machine) or
/// readable (time, speed, then each indicator's value, limit and level).
fn indicator_line(set: &IndicatorSet, json: bool) -> String {
    let block = BlockJson::of(set, true);
    if json {
        return serde_json::to_string(&block).unwrap_or_default();
    }
    let mut line = format!(
        "{} block {} {:.2}-{:.2} s speed={:.3}Hz cal={}",
        set.machine,
        set.block_sequence,
        block.start_s,
        block.end_s,
        set.speed_hz,
        if set.calibration_id.is_empty() {
            "-"
        } else {
            &set.calibration_id
        }
    );
    for i in &block.indicators {
        let num = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4e}"));
        line.push_str(&format!(
            " {}={}/{}:{}",
            i.name,
            num(i.value),
            num(i.alert),
            i.level.as_deref().unwrap_or("-")
        ));
    }
    line
}
