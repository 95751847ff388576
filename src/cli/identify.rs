//! `cyclomon identify`: the SDOF parameters {f_n, ζ, k} of Eq. 15 from a healthy
//! recording at any speed profile ([`cyclomon::model::identify`], model-spec §6).
//!
//! The recording gives the vibration and the shaft angle (`angle_rad`, else `tacho_v`, or
//! with `--tacholess` the angle estimated from the vibration, as `analyze` does);
//! the drive and the torque (`--torque`, else the `torque_nm` column, per sample) give
//! the model's event skeleton; the kernel between the two is fitted. Prints a summary,
//! or JSON (docs/reference.md §4) with `--json`; `--plot` draws the measured and the
//! fitted spectrum around the resonance.
//!
//! Exit codes: 0 also when the record is *not identifiable* (`"identifiable": false`
//! and the reason); 64 for a bad flag; 65 for bad data (too short for one block, no
//! angle or torque, the resonance above the band the sample rate allows).

use std::fmt::Write as _;
use std::path::PathBuf;

use cyclomon::drive::DriveGeometry;
use cyclomon::error::CliError;
use cyclomon::io::plot::{Chart, Marker, SeriesStyle, write_chart};
use cyclomon::io::read::read_recording_with;
use cyclomon::model::identify::{Fit, Identification, Identifier, Torque, healthy_skeleton};
use serde_json::json;

#[derive(Debug, clap::Args)]
#[command(after_help = "Example:\n  \
    cyclomon simulate --scenario configs/scenarios/table3.toml --out t3.csv\n  \
    cyclomon identify --input t3.csv --json --plot t3-fit.png")]
pub struct Args {
    /// Healthy recording: CSV (docs/reference.md §3), WAV, MATLAB MAT or NI TDMS, with
    /// the shaft angle (`angle_rad`, or `tacho_v`; or none with --tacholess).
    #[arg(long, value_name = "FILE")]
    input: PathBuf,
    /// Drive description (TOML); default: the embedded FCA 25 G29 (paper Table 1).
    #[arg(long, value_name = "FILE")]
    drive: Option<PathBuf>,
    /// Input torque M_in [N·m] of the event weights; default: the `torque_nm` column.
    #[arg(long, value_name = "NM", allow_negative_numbers = true)]
    torque: Option<f64>,
    /// Sample rate [Hz]; default: derived from `time_s` (CSV) or the WAV header.
    #[arg(long, value_name = "HZ")]
    fs: Option<f64>,
    /// WAV channel map, e.g. `accel,angle,torque` (names: accel, accel_<ch>, angle, tacho, torque, -).
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    channels: Option<Vec<String>>,
    #[command(flatten)]
    layout: super::flags::CsvLayoutArgs,
    /// Acceleration channel (the `<ch>` of `accel_<ch>_m_s2`); default: the first.
    #[arg(long, value_name = "NAME")]
    channel: Option<String>,
    /// Use the `tacho_v` channel with N pulses per revolution (default when there is no `angle_rad`).
    #[arg(long, value_name = "N")]
    tacho_ppr: Option<u32>,
    #[command(flatten)]
    tacholess: super::flags::TacholessArgs,
    /// Print JSON (docs/reference.md §4) instead of a summary.
    #[arg(long)]
    json: bool,
    /// Write the measured and the fitted spectrum around the resonance as PNG.
    #[arg(long, value_name = "PNG")]
    plot: Option<PathBuf>,
}

fn check_flags(args: &Args) -> Result<(), CliError> {
    if let Some(t) = args.torque
        && !t.is_finite()
    {
        return Err(CliError::usage(format!(
            "--torque {t}: allowed a finite torque in N·m"
        )));
    }
    if let Some(f) = args.fs
        && !(f.is_finite() && f > 0.0)
    {
        return Err(CliError::usage(format!(
            "--fs {f}: must be a finite sample rate > 0 Hz"
        )));
    }
    if args.tacho_ppr == Some(0) {
        return Err(CliError::usage("--tacho-ppr 0: allowed 1 or more"));
    }
    Ok(())
}

/// The fit's numbers as JSON; `null` where not finite.
fn fit_json(fit: &Fit) -> serde_json::Value {
    json!({
        "fn_hz": fit.fn_hz,
        "zeta": fit.zeta,
        "k_n_per_m": fit.k_n_per_m,
        "fn_hz_stderr": fit.fn_hz_stderr,
        "zeta_stderr": fit.zeta_stderr,
        "k_n_per_m_stderr": fit.k_n_per_m_stderr,
        "residual_rms": fit.residual_rms,
        "residual_relative": fit.residual_relative,
        "f_statistic": fit.f_statistic,
        "window_hz": [fit.window_hz.0, fit.window_hz.1],
        "bins": fit.bins,
        "evaluations": fit.evaluations,
    })
}

pub fn run(args: Args) -> Result<(), CliError> {
    check_flags(&args)?;
    let drive = match &args.drive {
        Some(p) => cyclomon::io::read_drive(p)?,
        None => DriveGeometry::fca25g29(),
    };
    let rec = read_recording_with(
        &args.input,
        args.fs,
        args.channels.as_deref(),
        &args.layout.layout(),
    )?;
    let input = args.input.display();
    let fs = rec.sample_rate_hz;
    let accel = match &args.channel {
        None => rec.accel.first(),
        Some(name) => rec.accel.iter().find(|c| &c.name == name),
    }
    .ok_or_else(|| {
        let names: Vec<String> = rec.accel.iter().map(|c| c.column_name()).collect();
        CliError::data(format!(
            "{input}: no acceleration channel {} (the recording has: {})",
            args.channel.as_deref().unwrap_or(""),
            names.join(", ")
        ))
    })?;
    // The shaft angle as `analyze` finds it: the encoder column, else the tacho (from its
    // first pulse on), or with --tacholess the vibration's own reference line.
    let feed = super::analyze::prepare(
        &args.input,
        args.tacho_ppr,
        None,
        args.layout.layout().angle_counts_per_rev().is_some(),
        &rec,
        accel,
        true,
        args.tacholess.settings(f64::from(drive.pins)),
    )?;
    let (first, usable, angle_source) = (feed.first, feed.samples, feed.source);
    let vibration = &feed.recording.accel[0].values[..usable];
    let angle = &feed.angle()[..usable];
    let (torque, torque_label) = match (args.torque, rec.torque_nm.as_deref()) {
        (Some(t), _) => (Torque::Constant(t), format!("{t} N·m (--torque)")),
        (None, Some(col)) => {
            let col = col.get(first..first + usable).ok_or_else(|| {
                CliError::data(format!(
                    "{input}: column `torque_nm` holds {} samples, the vibration {}",
                    col.len(),
                    accel.values.len()
                ))
            })?;
            let mean = col.iter().sum::<f64>() / col.len().max(1) as f64;
            (
                Torque::PerSample(col),
                format!("mean {mean:.4} N·m (column torque_nm)"),
            )
        }
        (None, None) => {
            return Err(CliError::data(format!(
                "{input}: no torque: the event weights need the input torque; pass --torque NM \
                 or record a `torque_nm` column"
            )));
        }
    };
    let (x, events) = healthy_skeleton(&drive, angle, torque);
    let mut identifier =
        Identifier::new(usable, fs).map_err(|e| CliError::data(format!("{input}: {e}")))?;
    let id = identifier
        .identify(&x, vibration, events)
        .map_err(|e| CliError::data(format!("{input}: {e}")))?;

    if let Some(path) = &args.plot {
        write_plot(path, &id)?;
    }
    let seconds = usable as f64 / fs;
    if args.json {
        let fit = id.fit.as_ref().filter(|_| id.identifiable);
        let num = |f: fn(&Fit) -> f64| fit.map(f);
        let out = json!({
            "identifiable": id.identifiable,
            "reason": id.reason,
            "fn_hz": num(|f| f.fn_hz),
            "zeta": num(|f| f.zeta),
            "k_n_per_m": num(|f| f.k_n_per_m),
            "fn_hz_stderr": num(|f| f.fn_hz_stderr),
            "zeta_stderr": num(|f| f.zeta_stderr),
            "k_n_per_m_stderr": num(|f| f.k_n_per_m_stderr),
            "residual_rms": num(|f| f.residual_rms),
            "candidate": id.fit.as_ref().filter(|_| !id.identifiable).map(fit_json),
            "fit": fit.map(fit_json),
            "events": id.events,
            "samples": usable,
            "seconds": seconds,
            "fs_hz": fs,
            "angle_source": angle_source,
        });
        let text = serde_json::to_string_pretty(&out)
            .map_err(|e| CliError::runtime(format!("cannot encode JSON: {e}")))?;
        return super::emit(&format!("{text}\n"));
    }
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{input}: {usable} samples ({seconds:.3} s at {fs} Hz), angle from the {angle_source}, \
         torque {torque_label}, {events} events"
    );
    match (&id.fit, id.identifiable) {
        (Some(f), true) => {
            let _ = writeln!(
                s,
                "f_n = {:.4} ± {:.2e} Hz\nζ   = {:.4e} ± {:.1e}\nk   = {:.4e} ± {:.1e} N/m\n\
                 residual RMS {:.3e} ({:.2} % of the window), F = {:.3e}, {} bins {:.2}–{:.2} Hz",
                f.fn_hz,
                f.fn_hz_stderr,
                f.zeta,
                f.zeta_stderr,
                f.k_n_per_m,
                f.k_n_per_m_stderr,
                f.residual_rms,
                100.0 * f.residual_relative,
                f.f_statistic,
                f.bins,
                f.window_hz.0,
                f.window_hz.1
            );
        }
        _ => {
            let _ = writeln!(
                s,
                "not identifiable: {}",
                id.reason.as_deref().unwrap_or("no fit")
            );
        }
    }
    super::emit(&s)
}

/// Measured against fitted spectrum over the fitted window (at most ~4000 points).
fn write_plot(path: &std::path::Path, id: &Identification) -> Result<(), CliError> {
    let sp = &id.spectrum;
    let Some(fit) = &id.fit else {
        // Not an error: an unidentifiable record still exits 0 with its reason.
        eprintln!(
            "cyclomon: no plot written to {}: nothing was fitted",
            path.display()
        );
        return Ok(());
    };
    let stride = sp.freq_hz.len().div_ceil(4000).max(1);
    let pick = |v: &[f64]| v.iter().step_by(stride).copied().collect::<Vec<f64>>();
    let title = if id.identifiable {
        format!(
            "SDOF fit: f_n = {:.3} Hz, ζ = {:.3e}, k = {:.3e} N/m",
            fit.fn_hz, fit.zeta, fit.k_n_per_m
        )
    } else {
        format!(
            "Not identifiable (best candidate f_n = {:.3} Hz, ζ = {:.3e})",
            fit.fn_hz, fit.zeta
        )
    };
    let mut chart = Chart::new(title, "frequency [Hz]", "amplitude [peak, input units]")
        .series(
            "measured",
            pick(&sp.freq_hz),
            pick(&sp.measured),
            SeriesStyle::Line,
        )
        .series(
            "fitted (kernel × skeleton + end transients)",
            pick(&sp.freq_hz),
            pick(&sp.fitted),
            SeriesStyle::Line,
        );
    chart.y_log = true;
    chart.markers = vec![Marker {
        x: fit.fn_hz,
        label: "f_n".into(),
    }];
    write_chart(path, &chart)?;
    Ok(())
}
