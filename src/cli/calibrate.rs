//! `cyclomon calibrate`: a calibration file from healthy recordings of one machine
//! ([`cyclomon::monitor::calibration_file`], docs/calibration.md).
//!
//! Every recording runs through the daemon's own pipeline (the configuration's analysis
//! settings, as `analyze`), and its blocks are grouped by operating-point bin. The SDOF
//! {f_n, ζ, k} is identified from each recording ([`cyclomon::model::identify`]; the
//! median of the identifiable ones), so that the model that fills in bins with too few
//! blocks is this machine's. The limits per bin and indicator come from the healthy
//! blocks' log-normal statistics at `--pfa`, or from the model × the configured factors;
//! the file says which. Prints the limits (and `--plot` draws them against speed).
//!
//! The shaft angle is found as `analyze` finds it, also with `--tacholess` (the angle
//! estimated from the vibration's reference line, [`super::analyze::prepare`]).
//!
//! Without `--torque` and a `torque_nm` column the calibration spans speed alone; the
//! model then runs at [`NOMINAL_TORQUE_NM`] (its scale absorbs the difference).
//!
//! Exit codes: 64 for a bad flag or configuration, 65 for bad data (a recording too
//! short for one block, without the needed columns, or with the resonance outside the
//! band its sample rate allows).

use std::fmt::Write as _;
use std::ops::Bound::{Excluded, Unbounded};
use std::path::PathBuf;

use cyclomon::error::CliError;
use cyclomon::io::plot::{Chart, SeriesStyle, write_chart};
use cyclomon::io::read::read_recording_with;
use cyclomon::model::identify::{Identifier, Torque, healthy_skeleton};
use cyclomon::monitor::OperatingPoint;
use cyclomon::monitor::calibration_file::{
    self, CalibrationFile, HealthyBlock, SourceInfo, TorqueCoverage,
};
use cyclomon::pipeline::calibrate::{CalibrationRequest, build_calibration};
use cyclomon::pipeline::{AngleSource, MachinePipeline, PipelineSettings, TorqueSource};
use cyclomon::service::config;

use super::analyze::{prepare, run_pipeline};
use super::flags;

/// The torque the model runs at for a calibration without torque [N·m] (Table 2's).
pub const NOMINAL_TORQUE_NM: f64 = 9.0;

#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  \
    cyclomon calibrate --input h1.csv --input h2.csv --machine press1 --torque 9 --out press1-cal.toml\n  \
    cyclomon analyze --input today.csv --torque 9 --calibration press1-cal.toml")]
pub struct Args {
    /// A healthy recording (CSV, WAV, MATLAB MAT or NI TDMS); repeat for more.
    #[arg(long, value_name = "FILE", required = true)]
    input: Vec<PathBuf>,
    /// The machine the recordings are of (its id is in the file; with --config, the
    /// configured machine whose drive and analysis settings apply).
    #[arg(long, value_name = "ID")]
    machine: String,
    /// The daemon's configuration (default: the embedded one).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Drive description (TOML); default: the machine's.
    #[arg(long, value_name = "FILE")]
    drive: Option<PathBuf>,
    /// Input torque [N·m] of every recording; default: each recording's `torque_nm`
    /// column; without either the calibration spans speed alone.
    #[arg(long, value_name = "NM", allow_negative_numbers = true, value_parser = flags::finite())]
    torque: Option<f64>,
    /// Per-block false-alarm probability of the machine's alert on healthy data (danger:
    /// 1/100 of it); 0 < P < 0.5.
    #[arg(long, value_name = "P", default_value_t = 1e-4, value_parser = flags::real(Excluded(0.0), Excluded(0.5)))]
    pfa: f64,
    /// Where to write the calibration (TOML).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// R, revolutions per block; default: the configuration's `analysis.revs_per_block`.
    #[arg(long, value_name = "R", value_parser = flags::int::<usize>(1, 100_000))]
    revs_per_block: Option<usize>,
    /// K, samples per revolution; default: the configuration's `analysis.samples_per_rev`.
    #[arg(long, value_name = "K", value_parser = flags::even(8, 65_536))]
    samples_per_rev: Option<usize>,
    /// Sample rate [Hz]; default: derived from `time_s` (CSV) or the WAV header.
    #[arg(long, value_name = "HZ", value_parser = flags::real(Excluded(0.0), Unbounded))]
    fs: Option<f64>,
    /// WAV channel map, e.g. `accel,angle`.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    channels: Option<Vec<String>>,
    #[command(flatten)]
    layout: super::flags::CsvLayoutArgs,
    /// Use the `tacho_v` channel with N pulses per revolution.
    #[arg(long, value_name = "N", value_parser = flags::int::<u32>(1, 1_000_000))]
    tacho_ppr: Option<u32>,
    #[command(flatten)]
    tacholess: flags::TacholessArgs,
    /// Draw the alert and danger limits of every indicator against speed (PNG).
    #[arg(long, value_name = "PNG")]
    plot: Option<PathBuf>,
}

/// One recording, read and prepared.
struct Prepared {
    source: SourceInfo,
    feed: super::analyze::Feed,
    channel: String,
    torque: Option<f64>,
}

pub fn run(args: Args) -> Result<(), CliError> {
    if !cyclomon::service::keys::is_valid_machine_id(&args.machine) {
        return Err(CliError::usage(format!(
            "--machine \"{}\": allowed a machine id of [a-z0-9_-], 1 to 64 characters",
            args.machine
        )));
    }
    let settings = config::load(args.config.as_deref())?;
    let template = match (&args.config, settings.machine(&args.machine)) {
        (_, Some(m)) => m.clone(),
        (None, None) => settings
            .machines
            .first()
            .cloned()
            .ok_or_else(|| CliError::usage("the embedded configuration has no machine"))?,
        (Some(p), None) => {
            return Err(CliError::usage(format!(
                "--machine {}: {} has no [machines.{}]",
                args.machine,
                p.display(),
                args.machine
            )));
        }
    };
    let mut machine = template.clone();
    machine.id = args.machine.clone();
    if let Some(p) = &args.drive {
        machine.drive = cyclomon::io::read_drive(p)?;
    }
    let mut analysis = settings.analysis.clone();
    analysis.revs_per_block = args.revs_per_block.unwrap_or(analysis.revs_per_block);
    analysis.samples_per_rev = args.samples_per_rev.unwrap_or(analysis.samples_per_rev);

    // Read every recording; the torque decides what the bins span.
    let mut prepared = Vec::new();
    for path in &args.input {
        let bytes = std::fs::read(path)
            .map_err(|e| CliError::data(format!("{}: cannot read it: {e}", path.display())))?;
        let rec = read_recording_with(
            path,
            args.fs,
            args.channels.as_deref(),
            &args.layout.layout(),
        )?;
        let accel = rec.accel.first().ok_or_else(|| {
            CliError::data(format!(
                "{}: no acceleration column (accel_m_s2 or accel_<ch>_m_s2)",
                path.display()
            ))
        })?;
        let torque_stream = args.torque.is_none() && rec.torque_nm.is_some();
        let torque = args.torque.or_else(|| {
            rec.torque_nm
                .as_deref()
                .filter(|c| !c.is_empty())
                .map(|c| c.iter().sum::<f64>() / c.len() as f64)
        });
        let feed = prepare(
            path,
            args.tacho_ppr,
            None,
            args.layout.layout().angle_counts_per_rev().is_some(),
            &rec,
            accel,
            torque_stream,
            args.tacholess.settings(f64::from(machine.drive.pins)),
        )?;
        let channel = if accel.name.is_empty() {
            "accel".to_string()
        } else {
            accel.name.clone()
        };
        prepared.push(Prepared {
            source: SourceInfo {
                name: path.file_name().map_or_else(
                    || path.display().to_string(),
                    |n| n.to_string_lossy().into(),
                ),
                samples: rec.len() as u64,
                duration_s: rec.duration_s(),
                sha256: calibration_file::sha256_hex(&bytes),
                blocks: 0,
            },
            feed,
            channel,
            torque,
        });
    }
    let with_torque = prepared.iter().filter(|p| p.torque.is_some()).count();
    if with_torque != 0 && with_torque != prepared.len() {
        return Err(CliError::data(
            "some recordings have a torque_nm column and some do not: give --torque NM for all, \
             or calibrate them apart",
        ));
    }
    let coverage = if with_torque == 0 {
        TorqueCoverage::None
    } else {
        TorqueCoverage::Binned
    };
    let fs = prepared[0].feed.recording.sample_rate_hz;
    if let Some(p) = prepared
        .iter()
        .find(|p| (p.feed.recording.sample_rate_hz / fs - 1.0).abs() > 1e-9)
    {
        return Err(CliError::data(format!(
            "{}: sampled at {} Hz, the first recording at {fs} Hz: calibrate recordings of one sample rate",
            p.source.name, p.feed.recording.sample_rate_hz
        )));
    }

    // The speed window: the configured one, or the recordings' own (as `analyze`).
    if args.config.is_none() {
        let min = prepared
            .iter()
            .map(|p| p.feed.speed.1.max(p.feed.speed.0 / 8.0))
            .fold(f64::INFINITY, f64::min);
        let max = prepared.iter().map(|p| p.feed.speed.2).fold(0.0, f64::max);
        machine.speed_min_hz = min;
        machine.speed_max_hz = machine.speed_max_hz.max(2.0 * max);
    }

    // Identify the SDOF of each recording; the model runs with the median.
    let nominal = match coverage {
        TorqueCoverage::None => Some(NOMINAL_TORQUE_NM),
        TorqueCoverage::Binned => None,
    };
    let mut fits = Vec::new();
    for p in &prepared {
        let torque = p.torque.unwrap_or(NOMINAL_TORQUE_NM);
        let (x, events) =
            healthy_skeleton(&machine.drive, p.feed.angle(), Torque::Constant(torque));
        let vibration = &p.feed.recording.accel[0].values;
        let n = vibration.len().min(x.len());
        let mut identifier = Identifier::new(n, fs)
            .map_err(|e| CliError::data(format!("{}: {e}", p.source.name)))?;
        let id = identifier
            .identify(&x[..n], &vibration[..n], events)
            .map_err(|e| CliError::data(format!("{}: {e}", p.source.name)))?;
        match (&id.fit, id.identifiable) {
            (Some(f), true) => fits.push((f.fn_hz, f.zeta, f.k_n_per_m)),
            _ => eprintln!(
                "cyclomon calibrate: note: {}: the SDOF is not identifiable ({}); it does not vote",
                p.source.name,
                id.reason.as_deref().unwrap_or("no fit")
            ),
        }
    }

    let mut ps: PipelineSettings =
        PipelineSettings::new(&analysis, &settings.thresholds, &settings.alarms, &{
            let mut m = machine.clone();
            m.accel_channels = vec![prepared[0].channel.clone()];
            m.angle_source = match prepared[0].feed.tacho_ppr {
                Some(pulses_per_rev) => AngleSource::Tacho { pulses_per_rev },
                None => AngleSource::Encoder,
            };
            m
        })
        .map_err(|e| CliError::usage(format!("the configuration: {e}")))?;
    ps.keep_spectra = false;
    let sdof_source = if fits.is_empty() {
        eprintln!(
            "cyclomon calibrate: note: no recording identifies the SDOF: the model keeps the configured one"
        );
        "configured"
    } else {
        let med = |k: usize| {
            let mut v: Vec<f64> = fits.iter().map(|f| [f.0, f.1, f.2][k]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        ps.model.sdof.natural_hz = med(0);
        ps.model.sdof.damping_ratio = med(1);
        let k = med(2);
        if k.is_finite() && k > 0.0 {
            ps.model.sdof.stiffness_n_per_m = k;
        }
        "identified"
    };

    // Every recording's blocks.
    let mut runs = Vec::new();
    let r = ps.revs_per_block;
    for p in prepared {
        let mut s = ps.clone();
        s.machine.accel_channels = vec![p.channel.clone()];
        s.machine.angle_source = match p.feed.tacho_ppr {
            Some(pulses_per_rev) => AngleSource::Tacho { pulses_per_rev },
            None => AngleSource::Encoder,
        };
        s.machine.torque = match (args.torque, p.feed.torque_stream) {
            (Some(nm), _) => TorqueSource::Fixed { nm },
            (None, true) => TorqueSource::Stream {
                initial_nm: p.torque.unwrap_or(f64::NAN),
            },
            (None, false) => TorqueSource::Fixed { nm: f64::NAN },
        };
        let revs = p.feed.speed.0 * p.feed.samples as f64 / fs;
        let mut pipeline = MachinePipeline::new(s)
            .map_err(|e| CliError::usage(format!("the analysis settings: {e}")))?;
        let name = p.source.name.clone();
        let mut source = p.source;
        let blocks = run_pipeline(&mut pipeline, p.feed, &p.channel, false, "calibrate")?;
        if blocks.is_empty() {
            return Err(CliError::data(format!(
                "{name}: too short for one block: it holds {revs:.1} revolutions, a block needs \
                 {r} whole revolutions in one direction (record longer, or lower --revs-per-block)"
            )));
        }
        source.blocks = blocks.len() as u64;
        let healthy: Vec<HealthyBlock> = blocks
            .iter()
            .filter(|b| b.quality.is_none())
            .map(|b| HealthyBlock {
                point: OperatingPoint::new(b.speed_hz, b.torque_nm),
                values: b.indicators.iter().map(|i| i.value).collect(),
            })
            .collect();
        runs.push((source, healthy));
    }

    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    let request = CalibrationRequest {
        machine: args.machine.clone(),
        created: calibration_file::rfc3339_utc(now),
        torque: coverage,
        pfa: args.pfa,
        sdof_source: sdof_source.into(),
        nominal_torque_nm: nominal,
        sample_rate_hz: fs,
        runs,
    };
    let file = build_calibration(&ps, request)
        .map_err(|e| CliError::data(format!("the calibration: {e}")))?;
    if file.bin.is_empty() {
        return Err(CliError::data(
            "no block of good quality at a speed inside the machine's window: nothing to calibrate",
        ));
    }
    std::fs::write(&args.out, file.to_toml())
        .map_err(|e| CliError::runtime(format!("cannot write {}: {e}", args.out.display())))?;
    if let Some(p) = &args.plot {
        plot(p, &file)?;
    }
    super::emit(&summary(&file, &args.out.display().to_string()))
}

fn summary(f: &CalibrationFile, out: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "calibration {} of machine {} (drive {}), written to {out}",
        f.id, f.machine, f.drive
    );
    let _ = writeln!(
        s,
        "model: f_n = {:.2} Hz, ζ = {:.3e}, k = {:.3e} N/m ({}), scale {:.4e} sensor units per model unit",
        f.model.fn_hz, f.model.zeta, f.model.stiffness_n_per_m, f.model.sdof_source, f.model.scale
    );
    let _ = writeln!(
        s,
        "limits: log-normal, alert at a per-block false-alarm probability of {:.1e} ({:.1e} per indicator), danger at {:.1e}{}",
        f.statistics.pfa_alert,
        f.statistics.pfa_alert_per_indicator,
        f.statistics.pfa_danger,
        if f.speed_only() {
            "; no torque: the bins span speed alone"
        } else {
            ""
        }
    );
    for src in &f.sources {
        let _ = writeln!(
            s,
            "source {}: {} samples, {:.2} s, {} blocks, sha256 {}",
            src.name, src.samples, src.duration_s, src.blocks, src.sha256
        );
    }
    for b in &f.bin {
        let _ = writeln!(s, "bin {} ({} blocks):", b.label, b.blocks);
        for i in &b.indicator {
            let _ = writeln!(
                s,
                "  {:<14} {:<5} n_eff {:>7.1}  median {:>11.4e}  alert {:>11.4e}  danger {:>11.4e}",
                i.name,
                i.source.as_str(),
                i.effective_blocks,
                i.median,
                i.alert,
                i.danger
            );
        }
    }
    s
}

/// Alert (line) and danger (dots) of every indicator against the bins' speeds.
fn plot(path: &std::path::Path, f: &CalibrationFile) -> Result<(), CliError> {
    let mut chart = Chart::new(
        format!("Limits of calibration {}", f.id),
        "input speed [Hz]",
        "limit [RMS, sensor units]",
    );
    chart.y_log = true;
    let Some(first) = f.bin.first() else {
        return Ok(());
    };
    for (j, ind) in first.indicator.iter().enumerate() {
        let mut pts: Vec<(f64, f64, f64)> = f
            .bin
            .iter()
            .filter_map(|b| b.indicator.get(j).map(|i| (b.speed_hz, i.alert, i.danger)))
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        chart = chart
            .series(
                format!("{} alert", ind.name),
                pts.iter().map(|p| p.0).collect(),
                pts.iter().map(|p| p.1).collect(),
                SeriesStyle::LinePoints,
            )
            .series(
                format!("{} danger", ind.name),
                pts.iter().map(|p| p.0).collect(),
                pts.iter().map(|p| p.2).collect(),
                SeriesStyle::Line,
            );
    }
    write_chart(path, &chart)?;
    Ok(())
}
