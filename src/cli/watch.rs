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
//!
//! **Nothing lost across router outages** (issue 13.5). The alarm subscriber is a zenoh-ext
//! advanced subscriber: at start it asks the daemons' alarm publishers for their cache (a
//! late joiner catches up on the last `publish.alarm_cache` alarms of each machine), it
//! follows the publishers' liveliness tokens (a publisher that comes back after a router
//! outage is asked again) and their heartbeats (a number it has not received is asked for),
//! and it delivers each publisher's alarms once and in order. On top of that,
//! [`AlarmOrder`] shows each alarm once per (instance, machine, alarm_sequence) — a restarted
//! daemon puts again what it had not confirmed — and names every number it can no longer
//! get, on stderr (`MISSED`), as does a miss that zenoh-ext reports; `watch` then exits 4.
//! An alarm whose daemon's token has not been seen (yet) is held up to [`TOKEN_WAIT`] for it
//! — after an outage the recovered alarms can come before the token — and later ones wait
//! behind it, so the order holds.

use std::collections::{HashMap, VecDeque};
use std::time::Duration;

use cyclomon::error::{CliError, ExitCode};
use cyclomon::service::alarm_order::{AlarmOrder, Seen};
use cyclomon::service::codec::{decode_alarm, decode_protobuf};
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{Alarm, AlarmJson, BlockJson, IndicatorSet, names};
use cyclomon::service::trust::{LiveDaemons, Verdict};
use cyclomon::service::{logging, probe, session};
use tokio::time::Instant;
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::Sample;
use zenoh_ext::{
    AdvancedSubscriber, AdvancedSubscriberBuilderExt, HistoryConfig, Miss, RecoveryConfig,
    SampleMissListener,
};

/// The subscriber `watch` reads: plain for the indicator sets (not cached by the daemon),
/// advanced with history and recovery for the alarms.
enum Feed {
    Plain(zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>),
    Alarms {
        sub: AdvancedSubscriber<FifoChannelHandler<Sample>>,
        misses: SampleMissListener<FifoChannelHandler<Miss>>,
    },
}

impl Feed {
    async fn declare(session: &zenoh::Session, key: &str, alarms: bool) -> Result<Self, CliError> {
        let failed = |e: zenoh::Error| CliError::runtime(format!("cannot subscribe to {key}: {e}"));
        if !alarms {
            let sub = session.declare_subscriber(key).await.map_err(failed)?;
            return Ok(Self::Plain(sub));
        }
        let sub = session
            .declare_subscriber(key)
            .history(HistoryConfig::default().detect_late_publishers())
            .recovery(RecoveryConfig::default().heartbeat())
            .await
            .map_err(failed)?;
        let misses = sub.sample_miss_listener().await.map_err(failed)?;
        Ok(Self::Alarms { sub, misses })
    }

    fn samples(&self) -> &FifoChannelHandler<Sample> {
        match self {
            Self::Plain(s) => s.handler(),
            Self::Alarms { sub, .. } => sub.handler(),
        }
    }

    /// The next miss zenoh-ext reports (never, for the plain subscriber).
    async fn miss(&self) -> Option<Miss> {
        match self {
            Self::Plain(_) => std::future::pending().await,
            Self::Alarms { misses, .. } => misses.recv_async().await.ok(),
        }
    }
}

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
        let sub = Feed::declare(&session, &key, !args.indicators).await?;
        eprintln!(
            "cyclomon watch: subscribed to {key} via {}",
            args.zenoh.endpoint()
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
        let mut shown = Shown {
            seen: 0,
            order: AlarmOrder::default(),
            count: args.count,
            json: args.json,
        };
        let mut held: VecDeque<Held> = VecDeque::new();
        let mut zenoh_misses = 0u64;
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
                            // Alarms that waited for this token go now.
                            let mut judge = Judge { session: &session, topics: &topics, alive: &mut alive, checked: &mut checked };
                            if release(&mut judge, &mut held, &mut shown).await? {
                                break;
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
                miss = sub.miss() => {
                    let Some(miss) = miss else { continue };
                    zenoh_misses += u64::from(miss.nb());
                    eprintln!(
                        "cyclomon watch: MISSED {} alarm(s) of the alarm publisher {} of daemon \
                         session {}: no longer in its cache when asked for (raise \
                         publish.alarm_cache); `cyclomon history` still has them",
                        miss.nb(),
                        miss.source().eid(),
                        miss.source().zid()
                    );
                }
                () = tokio::time::sleep(HELD_TICK), if !held.is_empty() => {
                    let mut judge = Judge { session: &session, topics: &topics, alive: &mut alive, checked: &mut checked };
                    if release(&mut judge, &mut held, &mut shown).await? {
                        break;
                    }
                }
                sample = sub.samples().recv_async() => {
                    let Ok(sample) = sample else { break };
                    let encoding = sample.encoding().to_string();
                    let bytes = sample.payload().to_bytes();
                    if args.indicators {
                        match decode_protobuf::<IndicatorSet>(&encoding, names::INDICATOR_SET, &bytes) {
                            Ok(set) => {
                                super::emit(&format!("{}\n", indicator_line(&set, args.json)))?;
                                shown.seen += 1;
                                if shown.count.is_some_and(|n| shown.seen >= n) {
                                    break;
                                }
                            }
                            Err(e) => eprintln!(
                                "cyclomon watch: skipped a payload on {}: {e}",
                                sample.key_expr()
                            ),
                        }
                        continue;
                    }
                    match decode_alarm(&encoding, &bytes) {
                        Ok(alarm) => {
                            let sender = sample
                                .source_info()
                                .map(|si| si.source_id().zid().to_string());
                            held.push_back(Held {
                                alarm,
                                sender,
                                key: sample.key_expr().to_string(),
                                until: Instant::now() + TOKEN_WAIT,
                            });
                            let mut judge = Judge { session: &session, topics: &topics, alive: &mut alive, checked: &mut checked };
                            if release(&mut judge, &mut held, &mut shown).await? {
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
        missed_exit(shown.order.missed(), zenoh_misses)
    })
}

/// How long an alarm whose daemon's token has not been seen (yet) is held before it is
/// dropped as not a live daemon's: after a router outage the recovered alarms can come
/// before the token is routed again. Later alarms wait behind it (the order is kept).
const TOKEN_WAIT: Duration = Duration::from_secs(5);

/// How often held alarms are looked at again.
const HELD_TICK: Duration = Duration::from_millis(200);

/// Most alarms held at once; beyond, the oldest is decided at once.
const HELD_MAX: usize = 10_000;

/// An alarm received, not yet printed or dropped.
struct Held {
    alarm: Alarm,
    /// Who sent it (source info), if the transport says.
    sender: Option<String>,
    key: String,
    /// Until when it may wait for its daemon's token.
    until: Instant,
}

/// What was printed, and when to stop.
struct Shown {
    seen: u64,
    order: AlarmOrder,
    count: Option<u64>,
    json: bool,
}

/// What [`judge_alarm`] needs.
struct Judge<'a> {
    session: &'a zenoh::Session,
    topics: &'a Topics,
    alive: &'a mut LiveDaemons,
    checked: &'a mut HashMap<String, Instant>,
}

/// Prints (or drops) the held alarms in order, as far as none waits for its daemon's
/// token; whether `--count` is reached.
async fn release(
    j: &mut Judge<'_>,
    held: &mut VecDeque<Held>,
    shown: &mut Shown,
) -> Result<bool, CliError> {
    while let Some(h) = held.front() {
        let verdict = judge_alarm(
            j.session,
            j.topics,
            j.alive,
            j.checked,
            &h.alarm,
            h.sender.as_deref(),
        )
        .await;
        let waits = matches!(verdict, Verdict::NotDaemon(_))
            && awaits_token(j.alive, &h.alarm, h.sender.as_deref())
            && Instant::now() < h.until
            && held.len() <= HELD_MAX;
        if waits {
            return Ok(false);
        }
        let Some(h) = held.pop_front() else {
            break;
        };
        let line = believed_line(&h.alarm, &verdict, &h.key, shown.json)
            .filter(|_| in_order(&mut shown.order, &h.alarm));
        if let Some(line) = line {
            super::emit(&format!("{line}\n"))?;
            shown.seen += 1;
            if shown.count.is_some_and(|n| shown.seen >= n) {
                return Ok(true);
            }
        }
    }
    Ok(false)
}

/// Whether the alarm fails only for want of its daemon's token: it names a daemon session,
/// was sent by that session (or the transport does not say), and that token is not seen.
fn awaits_token(alive: &LiveDaemons, alarm: &Alarm, sender: Option<&str>) -> bool {
    !alarm.instance.is_empty()
        && !alarm.daemon_zid.is_empty()
        && sender.is_none_or(|s| s == alarm.daemon_zid)
        && !alive.holds(&alarm.instance, &alarm.daemon_zid)
}

/// Whether to print a believed alarm ([`AlarmOrder`]), saying on stderr what is missed,
/// late or numbered again.
fn in_order(order: &mut AlarmOrder, alarm: &Alarm) -> bool {
    let seen = order.observe(
        &alarm.instance,
        &alarm.machine,
        alarm.alarm_sequence,
        alarm.time_ns,
    );
    let (m, n) = (&alarm.machine, alarm.alarm_sequence);
    match &seen {
        Seen::New {
            missed: Some((a, b)),
        } => eprintln!(
            "cyclomon watch: MISSED alarm(s) #{a}..#{b} of machine {m} (daemon {}): they never \
             reached this watcher and the daemon no longer offers them; `cyclomon history \
             --machine {m}` has the recent ones",
            alarm.instance
        ),
        Seen::Late => eprintln!(
            "cyclomon watch: alarm #{n} of machine {m}, reported missed, arrived late: printed now"
        ),
        Seen::Restarted { last } => eprintln!(
            "cyclomon watch: daemon {} numbers the alarms of machine {m} again from #{n} (it was \
             at #{last}): restarted without its state?",
            alarm.instance
        ),
        _ => {}
    }
    seen.show()
}

/// The end of a watch: exit 4 if alarms were missed, saying how many.
fn missed_exit(numbers: u64, zenoh_misses: u64) -> Result<(), CliError> {
    if numbers == 0 && zenoh_misses == 0 {
        return Ok(());
    }
    Err(CliError {
        code: ExitCode::Missed,
        message: format!(
            "watch missed alarms: {numbers} alarm number(s) never received, {zenoh_misses} \
             reported lost by the alarm publishers' caches (see the MISSED lines above)"
        ),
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
