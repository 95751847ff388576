//! `cyclomon replay --input FILE --machine ID [--rate X] [--connect EP] [--loop]`: publishes a
//! recording (CSV, WAV or MAT, read as `analyze` reads it) as sensor batches over Zenoh, paced at
//! real time × `--rate` (`max` or 0: as fast as possible). The publishing flags and the
//! runner are shared with `cyclomon simulate --publish` (see `cyclomon::service::source`).
//!
//! The shaft angle goes out as the recording has it: `angle_rad` as `AngleBatch`es on
//! `{prefix}/{machine}/encoder`; or, for a recording with `tacho_v` and no `angle_rad` (or with
//! `--tacho-ppr N`, which then takes precedence over `angle_rad`), the tacho's rising edges as
//! `PulseBatch`es on `{prefix}/{machine}/tacho` with N pulses per revolution (default 1), for a
//! machine with `angle_source = "tacho"` and `tacho_ppr = N`.
//!
//! Exit codes: 64 for a bad flag, 65 for a recording that cannot be read or published, 1 when
//! no peer answers on the endpoint within `--connect-timeout-s` (default 3 s) or a put fails.

use std::ops::Bound::{Excluded, Included, Unbounded};
use std::path::PathBuf;
use std::time::Duration;

use cyclomon::error::CliError;
use cyclomon::io::read::read_recording_with;
use cyclomon::service::keys::Topics;
use cyclomon::service::probe::{self, MachineView, StreamDelta};
use cyclomon::service::source::{
    self, DEFAULT_BATCH_S, MAX_BATCH_S, Rate, RecordingSource, SampleSource, StreamConfig,
    ZenohSink,
};
use cyclomon::service::{logging, session};

/// The flags every publishing command shares.
#[derive(Debug, Clone, clap::Args)]
pub struct PublishArgs {
    /// Machine id the batches are published for (a [a-z0-9_-] id of the daemon's config).
    #[arg(long, value_name = "ID")]
    pub machine: Option<String>,
    /// Stream seconds per wall-clock second: 1 = real time, `max` (or 0) = as fast as possible.
    #[arg(
        long,
        value_name = "X",
        default_value = "1",
        allow_negative_numbers = true
    )]
    pub rate: String,
    #[command(flatten)]
    pub zenoh: super::ZenohArgs,
    /// Batch length [s].
    #[arg(
        long,
        value_name = "S",
        default_value_t = DEFAULT_BATCH_S,
        allow_negative_numbers = true,
        value_parser = super::flags::real(Excluded(0.0), Included(MAX_BATCH_S))
    )]
    pub batch_s: f64,
    /// Key chunk of an unnamed accelerometer channel (CSV column accel_m_s2, the simulator).
    #[arg(long, value_name = "NAME", default_value = "a1")]
    pub channel: String,
    /// Publish the torque too (for a machine with torque_stream = true).
    #[arg(long)]
    pub torque_stream: bool,
    /// How long to wait for a peer on the endpoint before giving up [s].
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "S",
        default_value_t = 3.0,
        value_parser = super::flags::real(Excluded(0.0), Included(600.0))
    )]
    pub connect_timeout_s: f64,
}

#[derive(Debug, clap::Args)]
#[command(after_help = "Examples:\n  \
    cyclomon replay --input pin.csv --machine drive1\n  \
    cyclomon replay --input pin.wav --channels accel,angle --machine drive1 --rate max --loop\n  \
    cyclomon replay --input tacho.csv --machine drive1 --tacho-ppr 2")]
pub struct Args {
    /// The recording: CSV (docs/reference.md §3), WAV or MATLAB MAT (`.mat`).
    #[arg(long, value_name = "FILE")]
    input: PathBuf,
    /// WAV channel map, e.g. accel,angle,torque.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    channels: Option<Vec<String>>,
    #[command(flatten)]
    layout: super::flags::CsvLayoutArgs,
    /// Sample rate [Hz] overriding the file's.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "HZ",
        value_parser = super::flags::real(Excluded(0.0), Unbounded)
    )]
    fs: Option<f64>,
    /// Start over at the end (sequence numbers and time go on) until interrupted.
    #[arg(long = "loop")]
    looping: bool,
    /// Publish the tacho_v column's rising edges (PulseBatch on {prefix}/{machine}/tacho) with N
    /// pulses per revolution instead of the encoder angle [default: 1 when the recording has
    /// tacho_v and no angle_rad].
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "N",
        value_parser = super::flags::int::<u32>(1, cyclomon::pipeline::feed::MAX_TACHO_PPR as u64)
    )]
    tacho_ppr: Option<u32>,
    #[command(flatten)]
    publish: PublishArgs,
    /// Print nothing on success.
    #[arg(long, short)]
    quiet: bool,
}

pub fn run(args: Args) -> Result<(), CliError> {
    let machine = args.publish.checked_machine()?;
    args.publish.checked_rate()?;
    let rec = read_recording_with(
        &args.input,
        args.fs,
        args.channels.as_deref(),
        &args.layout.layout(),
    )?;
    let tacho = args
        .tacho_ppr
        .or((rec.angle_rad.is_none() && rec.tacho_v.is_some()).then_some(1));
    let mut src = RecordingSource::new(rec, args.looping)
        .map_err(|e| CliError::data(format!("{}: {e}", args.input.display())))?;
    if let Some(ppr) = tacho {
        src = src
            .with_tacho(ppr)
            .map_err(|e| CliError::usage(format!("{}: {e}", args.input.display())))?;
        if !args.quiet {
            eprintln!(
                "cyclomon replay: {}: {} tacho pulses, {ppr} per revolution, published on the tacho key",
                args.input.display(),
                src.pulse_count().unwrap_or(0)
            );
        }
    }
    let channels: Vec<String> = src
        .channel_names()
        .into_iter()
        .map(|c| {
            if c.is_empty() {
                args.publish.channel.clone()
            } else {
                c
            }
        })
        .collect();
    let label = args.input.display().to_string();
    run_publish(
        &args.publish,
        &machine,
        Box::new(src),
        channels,
        "replay",
        &label,
        args.quiet,
    )
}

impl PublishArgs {
    /// The machine id, required and checked.
    pub fn checked_machine(&self) -> Result<String, CliError> {
        match self.machine.as_deref() {
            None => Err(CliError::usage(
                "--machine ID is required to publish (the machine id of the daemon's config)",
            )),
            Some(m) => super::machine_selector(Some(m)).map(str::to_owned),
        }
    }

    /// The pacing rate, checked.
    pub fn checked_rate(&self) -> Result<Rate, CliError> {
        self.rate
            .parse()
            .map_err(|a| CliError::usage(format!("--rate {}: {a}", self.rate)))
    }
}

/// What the daemon refused of this run, said on stderr; an error (exit 65) when a stream's
/// batches ended refused, so that a publisher whose data go nowhere does not exit 0.
fn report_refusals(what: &str, machine: &str, deltas: &[StreamDelta]) -> Result<(), CliError> {
    let mut failed = Vec::new();
    for d in deltas.iter().filter(|d| d.rejected > 0) {
        let line = format!(
            "the daemon rejected {} of {} batches on {machine}'s {} stream (last: {}: {})",
            d.rejected,
            d.seen(),
            d.stream,
            d.last_reason,
            d.last_detail
        );
        if d.ends_refused {
            failed.push(line);
        } else {
            eprintln!("cyclomon {what}: {line}; it took the stream up again after that");
        }
    }
    for d in deltas.iter().filter(|d| d.dropped > 0) {
        eprintln!(
            "cyclomon {what}: the daemon's ingest queue dropped {} of {} batches on {machine}'s {} stream \
             (publishing faster than it analyses: lower --rate)",
            d.dropped,
            d.seen(),
            d.stream
        );
    }
    if failed.is_empty() {
        return Ok(());
    }
    Err(CliError::data(format!(
        "{}; see `cyclomon status --machine {machine}` and docs/operations.md (What happens to bad data)",
        failed.join("; ")
    )))
}

/// Opens the session, waits for a peer, publishes until the source ends or Ctrl-C, closes.
pub(crate) fn run_publish(
    p: &PublishArgs,
    machine: &str,
    src: Box<dyn SampleSource>,
    accel_channels: Vec<String>,
    what: &str,
    label: &str,
    quiet: bool,
) -> Result<(), CliError> {
    logging::init("warn,zenoh=error", false);
    let rate = p.checked_rate()?;
    let cfg = StreamConfig {
        topics: Topics::new(p.zenoh.prefix.clone()),
        machine: machine.to_string(),
        accel_channels,
        sensor_prefix: what.to_string(),
        batch_s: p.batch_s,
        rate,
        start_ns: cyclomon::service::clock::now_ns(),
        behind_clock: true,
        torque: p.torque_stream,
    };
    let config = p.zenoh.client_config()?;
    let rt = session::runtime()?;
    let wait = Duration::from_secs_f64(p.connect_timeout_s);
    rt.block_on(async move {
        let session = session::open(config).await?;
        let result = async {
            source::wait_connected(&session, &p.zenoh.endpoint(), wait).await?;
            // Is a daemon there, and does it know the machine? (Its liveliness token
            // comes with the connection.)
            let view = probe::machine_view(
                &session,
                &cfg.topics,
                machine,
                wait.min(Duration::from_secs(1)),
            )
            .await;
            if let Some(msg) = view.unknown_message(machine) {
                return Err(CliError::usage(msg));
            }
            if view == MachineView::NoDaemon && !quiet {
                eprintln!(
                    "cyclomon {what}: no cyclomon daemon is alive on this network (no liveliness \
                     token under {}); publishing anyway",
                    cfg.topics.liveliness_all()
                );
            }
            let first = cfg.topics.accel(machine, &cfg.accel_channels[0]);
            if !source::wait_subscribed(&session, &first, wait).await && !quiet {
                eprintln!("cyclomon {what}: nobody subscribes to {first} yet; publishing anyway");
            }
            let stop = async {
                let _ = tokio::signal::ctrl_c().await;
            };
            let mut sink = ZenohSink { session: &session };
            let stats = source::publish(&mut sink, &cfg, src, stop).await?;
            let deltas = match &view {
                MachineView::Known(before) => {
                    probe::settle(
                        &session,
                        &cfg.topics,
                        machine,
                        before,
                        stats.messages,
                        Duration::from_secs(3),
                    )
                    .await
                }
                _ => Vec::new(),
            };
            Ok::<_, CliError>((stats, deltas))
        }
        .await;
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
        let (stats, deltas) = result?;
        if !quiet {
            eprintln!(
                "cyclomon {what}: {label}: {} batches per stream ({} messages, {:.3} s of data) \
                 for machine {machine} via {}{}",
                stats.rounds,
                stats.messages,
                stats.stream_s,
                p.zenoh.endpoint(),
                if stats.stopped { ", interrupted" } else { "" }
            );
        }
        report_refusals(what, machine, &deltas)?;
        Ok::<(), CliError>(())
    })
}
