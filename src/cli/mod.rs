//! Command-line interface: raw arguments (clap) → a subcommand of the library.
//!
//! Each subcommand lives in its own file and returns `Result<(), CliError>`;
//! `main` prints the error once and exits with its code (docs/reference.md §2:
//! 0 ok, 1 runtime failure, 64 usage or config error, 65 bad input data).

use clap::{Parser, Subcommand};
use cyclomon::error::{CliError, ExitCode};

mod ack;
mod analyze;
mod calibrate;
mod daemon_loop;
mod demo;
mod flags;
mod identify;
mod loads;
mod orders;
mod progress;
mod replay;
mod run;
mod simulate;
mod status;
mod validate;
mod watch;

/// Condition monitoring for cycloidal gear drives.
#[derive(Debug, Parser)]
#[command(name = "cyclomon", version = cyclomon::VERSION, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the daemon: subscribe to sensor streams, analyse, publish alarms and metrics.
    Run(run::Args),
    /// Daemon and simulator in one process on the embedded default; prints the alarms.
    Demo(demo::Args),
    /// Print the drive's characteristic orders (and their frequencies at a speed).
    Orders(orders::Args),
    /// Order analysis of a recording: order spectrum, peaks, indicators, plots.
    Analyze(Box<analyze::Args>),
    /// Build a calibration file (limits per operating point) from healthy recordings.
    Calibrate(Box<calibrate::Args>),
    /// Identify the SDOF resonance {f_n, ζ, k} of the model from a healthy recording.
    Identify(Box<identify::Args>),
    /// Internal loads of every disc at a crank angle (§3.2) and the efficiency (§3.3).
    Loads(loads::Args),
    /// Ask a running daemon (Zenoh queryable) for the state of its machines.
    Status(status::Args),
    /// Check a daemon configuration: exit 0, or list every error and exit 64.
    Validate(validate::Args),
    /// Print alarms as they are published (JSON lines with --json).
    Watch(watch::Args),
    /// Acknowledge one machine's latched alarms as a named operator.
    Ack(ack::AckArgs),
    /// Print one machine's alarm history (acknowledgements included).
    History(ack::HistoryArgs),
    /// Simulate the paper's signal model (§2.2) and write a recording (CSV, WAV or MAT).
    Simulate(Box<simulate::Args>),
    /// Publish a recording (CSV/WAV/MAT) as sensor batches over Zenoh, paced at real time × --rate.
    Replay(Box<replay::Args>),
}

/// How a client command reaches the daemon's Zenoh network (shared by `watch`,
/// `status`, `simulate --publish` and `replay`).
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct ZenohArgs {
    /// Zenoh endpoint to connect to (default: tcp/127.0.0.1:7447, or the endpoints of
    /// --zenoh-config; given with it, it replaces the file's).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Option<String>,
    /// A Zenoh JSON5 configuration file (e.g. client mode to a router with TLS).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<std::path::PathBuf>,
    /// Key prefix of the daemon.
    #[arg(long, default_value = "cyclomon")]
    pub prefix: String,
}

impl ZenohArgs {
    /// The client session configuration these flags describe.
    pub fn client_config(&self) -> Result<zenoh::Config, CliError> {
        Ok(cyclomon::service::session::client_config(
            self.connect.as_deref(),
            self.zenoh_config.as_deref(),
        )?)
    }

    /// Where the session connects, for messages: the endpoint, or the file that names it.
    pub fn endpoint(&self) -> String {
        match (&self.connect, &self.zenoh_config) {
            (Some(ep), _) => ep.clone(),
            (None, Some(file)) => format!("the endpoints of {}", file.display()),
            (None, None) => cyclomon::service::session::DEFAULT_ENDPOINT.to_string(),
        }
    }
}

/// The key chunk for `--machine`: the id, checked, or `*` for every machine.
pub(crate) fn machine_selector(machine: Option<&str>) -> Result<&str, CliError> {
    match machine {
        None => Ok("*"),
        Some(m) if cyclomon::service::keys::is_valid_machine_id(m) => Ok(m),
        Some(m) => Err(CliError::usage(format!(
            "--machine \"{m}\": allowed a machine id of [a-z0-9_-], 1 to 64 characters"
        ))),
    }
}

/// Parses the arguments, runs the subcommand and turns its result into an exit code.
pub fn main() -> std::process::ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() {
                ExitCode::Usage
            } else {
                ExitCode::Ok
            };
            let _ = e.print();
            return std::process::ExitCode::from(code as u8);
        }
    };
    let result: Result<(), CliError> = match cli.command {
        Command::Run(args) => run::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Orders(args) => orders::run(args),
        Command::Analyze(args) => analyze::run(*args),
        Command::Identify(args) => identify::run(*args),
        Command::Calibrate(args) => calibrate::run(*args),
        Command::Loads(args) => loads::run(args),
        Command::Status(args) => status::run(args),
        Command::Validate(args) => validate::run(args),
        Command::Watch(args) => watch::run(args),
        Command::Ack(args) => ack::run_ack(args),
        Command::History(args) => ack::run_history(args),
        Command::Simulate(args) => simulate::run(*args),
        Command::Replay(args) => replay::run(*args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cyclomon: {}", e.message);
            std::process::ExitCode::from(e.code as u8)
        }
    }
}

/// Writes to stdout; a closed pipe (`| head`) is not an error.
pub(crate) fn emit(text: &str) -> Result<(), CliError> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    match stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
    {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(CliError::runtime(format!("cannot write to stdout: {e}"))),
    }
}
