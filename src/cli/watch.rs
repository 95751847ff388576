//! `cyclomon watch [--machine ID] [--json] [--connect EP]`: subscribes to
//! `{prefix}/{machine|*}/alarm` and prints each alarm as it comes: one readable line, or one
//! JSON object per line with `--json` (the keys of docs/reference.md §6). Undecodable payloads are
//! reported on stderr and skipped.

use std::time::Duration;

use cyclomon::error::CliError;
use cyclomon::service::codec::decode_alarm;
use cyclomon::service::keys::Topics;
use cyclomon::service::proto::AlarmJson;
use cyclomon::service::{logging, session};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Only this machine's alarms (default: every machine).
    #[arg(long, value_name = "ID")]
    machine: Option<String>,
    /// Print JSON lines instead of readable lines.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    zenoh: super::ZenohArgs,
    /// Exit after this many alarms (default: run until interrupted).
    #[arg(long, value_name = "N")]
    count: Option<u64>,
    /// Log as JSON lines.
    #[arg(long)]
    log_json: bool,
}

pub fn run(args: Args) -> Result<(), CliError> {
    // Zenoh warns about its own start-up conditions; a client only needs errors from it.
    logging::init("warn,zenoh=error", args.log_json);
    let machine = super::machine_selector(args.machine.as_deref())?;
    let key = Topics::new(args.zenoh.prefix.clone()).alarm(machine);
    let config = args.zenoh.client_config()?;
    let rt = session::runtime()?;
    rt.block_on(async move {
        let session = session::open(config).await?;
        let sub = session
            .declare_subscriber(key.as_str())
            .await
            .map_err(|e| CliError::runtime(format!("cannot subscribe to {key}: {e}")))?;
        eprintln!("cyclomon watch: subscribed to {key} via {}", args.zenoh.connect);
        let mut seen = 0u64;
        loop {
            tokio::select! {
                sample = sub.recv_async() => {
                    let Ok(sample) = sample else { break };
                    let encoding = sample.encoding().to_string();
                    match decode_alarm(&encoding, &sample.payload().to_bytes()) {
                        Ok(alarm) => {
                            if args.json {
                                let line = serde_json::to_string(&AlarmJson::from(&alarm))
                                    .map_err(|e| CliError::runtime(format!("cannot write JSON: {e}")))?;
                                println!("{line}");
                            } else {
                                println!("{}", alarm.display_line());
                            }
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
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
        Ok::<(), CliError>(())
    })
}
