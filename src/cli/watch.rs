//! `cyclomon watch [--machine ID] [--json] [--indicators] [--connect EP]`: subscribes to
//! `{prefix}/{machine|*}/alarm` and prints each alarm as it comes: one readable line, or one
//! JSON object per line with `--json` (the keys of docs/reference.md §6). With
//! `--indicators` it follows `{prefix}/{machine|*}/indicators` instead: the daemon's
//! `IndicatorSet` of every block, as a line, or with `--json` the block object of
//! `analyze --json`'s `blocks` plus `"machine"` (docs/reference.md §4), times in seconds
//! from the first sample the daemon received for that machine. Undecodable payloads are
//! reported on stderr and skipped. It follows the daemons' liveliness tokens too and says
//! on stderr when none is alive (after a second) and when one comes or goes.

use std::time::Duration;

use cyclomon::error::CliError;
use cyclomon::service::codec::{decode_alarm, decode_protobuf};
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::{AlarmJson, BlockJson, IndicatorSet, names};
use cyclomon::service::{logging, session};

/// How long `watch` waits for a daemon's liveliness token before it says none is alive.
const NO_DAEMON_AFTER: Duration = Duration::from_secs(1);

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
        // alive, and when one comes or goes, so that silence is never mistaken for health.
        let token_key = topics.liveliness("*");
        let daemons = session
            .liveliness()
            .declare_subscriber(token_key.as_str())
            .history(true)
            .await
            .map_err(|e| CliError::runtime(format!("cannot follow {token_key}: {e}")))?;
        let mut alive: std::collections::BTreeSet<String> = std::collections::BTreeSet::new();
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
                    let instance = token
                        .key_expr()
                        .as_str()
                        .rsplit('/')
                        .next()
                        .unwrap_or_default()
                        .to_string();
                    match token.kind() {
                        zenoh::sample::SampleKind::Put => {
                            if alive.insert(instance.clone()) {
                                eprintln!("cyclomon watch: daemon {instance} is alive");
                            }
                        }
                        zenoh::sample::SampleKind::Delete => {
                            alive.remove(&instance);
                            eprintln!(
                                "cyclomon watch: daemon {instance} has gone (its liveliness token was \
                                 withdrawn); {} daemon(s) alive",
                                alive.len()
                            );
                        }
                    }
                }
                sample = sub.recv_async() => {
                    let Ok(sample) = sample else { break };
                    let encoding = sample.encoding().to_string();
                    let bytes = sample.payload().to_bytes();
                    let line = if args.indicators {
                        decode_protobuf::<IndicatorSet>(&encoding, names::INDICATOR_SET, &bytes)
                            .map(|set| indicator_line(&set, args.json))
                    } else {
                        decode_alarm(&encoding, &bytes).map(|alarm| {
                            if args.json {
                                serde_json::to_string(&AlarmJson::from(&alarm)).unwrap_or_default()
                            } else {
                                alarm.display_line()
                            }
                        })
                    };
                    match line {
                        Ok(line) => {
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
