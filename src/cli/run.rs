//! `cyclomon run --config FILE`: the daemon (docs/reference.md §2). Loads and checks the
//! configuration (exit 64 with every problem), starts [`cyclomon::service::daemon::Daemon`],
//! then waits for signals: SIGINT / SIGTERM stop it within `--grace-s`, SIGHUP re-reads the
//! configuration file and applies thresholds and alarm settings in place (a bad new file is
//! refused, the old settings stay). Under systemd (`Type=notify`) it reports READY=1 once
//! ready, STATUS= lines, WATCHDOG=1 while every worker makes progress, and STOPPING=1.

use std::ops::Bound::{Excluded, Included};
use std::path::PathBuf;
use std::time::Duration;

use cyclomon::error::CliError;
use cyclomon::service::daemon::{Daemon, DaemonOptions};
use cyclomon::service::{config, logging, session};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The configuration file (TOML); without it, the embedded defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Log as JSON lines (same as `logging.json = true`).
    #[arg(long)]
    log_json: bool,
    /// Longest time to stop after SIGINT/SIGTERM [s].
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        default_value_t = 10.0,
        value_parser = super::flags::real(Excluded(0.0), Included(600.0))
    )]
    grace_s: f64,
}

pub fn run(args: Args) -> Result<(), CliError> {
    let settings = config::load(args.config.as_deref())?;
    logging::init(
        &settings.logging.level,
        settings.logging.json || args.log_json,
    );
    let rt = session::runtime()?;
    let grace = Duration::from_secs_f64(args.grace_s);
    rt.block_on(async move {
        let opts = DaemonOptions {
            config_path: args.config.clone(),
            metrics_bind: None,
        };
        let daemon = Daemon::start(settings, opts).await?;
        super::daemon_loop::serve(daemon, args.config.as_deref(), grace).await
    })
}
