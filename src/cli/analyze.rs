//! `cyclomon analyze`: offline order analysis of a recording (CSV or WAV).
//!
//! Drives the streaming core of `cyclomon::dsp` over the file: angle (encoder or
//! tacho) → angular resampling → blocks of R revolutions → order spectra (averaged)
//! → peaks and indicators at the drive's characteristic orders; plus a Welch
//! frequency spectrum. Prints a summary, or the JSON of DESIGN.md §4 with `--json`.
//!
//! With a torque (`--torque`, or the mean of a `torque_nm` column) the thresholds
//! come from the monitor as the daemon makes them (DESIGN.md §7): the bin of the
//! record's mean speed and the torque, the healthy model at the bin centre analysed
//! by the same chain ([`cyclomon::dsp::analysis`], [`cyclomon::monitor::ModelBaseline`]),
//! the factors of the embedded daemon defaults unless `--alert-db`/`--danger-db`
//! are given. The recording is taken in model units (`"scale": "model_units"`).
//! Each indicator of the averaged spectrum then gets `alert`, `danger` and `level`,
//! and the record a `diagnosis` and the `calibration` it was judged against.

use std::f64::consts::TAU;
use std::fmt::Write as _;
use std::path::PathBuf;

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::OrderOptions;
use cyclomon::dsp::analysis::{ChainSettings, OrderAnalysis};
use cyclomon::dsp::angle::{AngleUnit, unwrap_all};
use cyclomon::dsp::frequency::frequency_spectrum;
use cyclomon::dsp::indicators::{IndicatorValue, overall_rms};
use cyclomon::dsp::ordermap::OrderMap;
use cyclomon::dsp::peaks::largest_peaks;
use cyclomon::dsp::plan::{default_revs_per_block, default_samples_per_rev};
use cyclomon::dsp::spectrum::{Averaging, SpectrumAverager};
use cyclomon::dsp::tacho::{angle_from_pulses, pulse_times, smooth_count_angle};
use cyclomon::dsp::tracker::TrackerSettings;
use cyclomon::dsp::window::WindowKind;
use cyclomon::error::CliError;
use cyclomon::io::heatmap::write_order_map;
use cyclomon::io::plot::{Chart, Marker, SeriesStyle, write_chart};
use cyclomon::io::read::read_recording;
use cyclomon::model::simulator::SimConfig;
use cyclomon::monitor::diagnosis::{DEFAULT_TOLERANCE, diagnose_orders};
use cyclomon::monitor::{
    BinSpec, CacheConfig, Calibration, CalibrationCache, Diagnosis, Factor, Level, Lookup,
    ModelBaseline, OperatingPoint, ThresholdFactors, Thresholds,
};
use cyclomon::service::config::Settings;
use serde_json::json;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Recording: CSV (DESIGN.md §3) or WAV (with --channels).
    #[arg(long, value_name = "FILE")]
    input: PathBuf,
    /// Drive description (TOML); default: the embedded FCA 25 G29 of the paper's Table 1.
    #[arg(long, value_name = "FILE")]
    drive: Option<PathBuf>,
    /// Sample rate [Hz]; default: derived from `time_s` (CSV) or the WAV header.
    #[arg(long, value_name = "HZ")]
    fs: Option<f64>,
    /// K, samples per revolution (even, 8–65536); default: from the drive's highest order.
    #[arg(long, value_name = "K")]
    samples_per_rev: Option<usize>,
    /// R, revolutions per block (1–100000); default: resolves the drive's closest orders.
    #[arg(long, value_name = "R")]
    revs_per_block: Option<usize>,
    /// Use the `tacho_v` channel with N pulses per revolution (default when there is no `angle_rad`).
    #[arg(long, value_name = "N")]
    tacho_ppr: Option<u32>,
    /// The angle column holds encoder counts, N per revolution (wrapping every N counts).
    #[arg(long, value_name = "N")]
    counts_per_rev: Option<f64>,
    /// WAV channel map, e.g. `accel,angle` (names: accel, accel_<ch>, angle, tacho, torque, -).
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    channels: Option<Vec<String>>,
    /// Acceleration channel to analyse (the `<ch>` of `accel_<ch>_m_s2`); default: the first.
    #[arg(long, value_name = "NAME")]
    channel: Option<String>,
    /// Window: hann, flattop or rectangular.
    #[arg(long, default_value = "hann")]
    window: WindowKind,
    /// Block overlap, 0 to 0.95.
    #[arg(long, default_value_t = 0.0)]
    overlap: f64,
    /// Exponential averaging with this weight of the newest block (0 < α ≤ 1); default: linear.
    #[arg(long, value_name = "ALPHA")]
    exp_average: Option<f64>,
    /// Indicator band: ± this many bins around each characteristic order.
    #[arg(long, value_name = "BINS", default_value_t = 1)]
    band_bins: usize,
    /// Number of peaks to report.
    #[arg(long, value_name = "N", default_value_t = 10)]
    peaks: usize,
    /// Discs a housing-pin fault is assumed to span: its indicator sits at this order
    /// (1: on the rotation line; 3 on the FCA25: on `rotation_3`).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pin_fault_discs: u32,
    /// Input torque [N·m] for the model-calibrated thresholds; default: the mean of the
    /// `torque_nm` column, if any (without either, no thresholds are reported).
    #[arg(long, value_name = "NM", allow_negative_numbers = true)]
    torque: Option<f64>,
    /// Alert limit = healthy baseline + this many amplitude dB; default: the daemon's (6 dB).
    #[arg(long, value_name = "DB")]
    alert_db: Option<f64>,
    /// Danger limit = healthy baseline + this many amplitude dB; default: the daemon's (12 dB).
    #[arg(long, value_name = "DB")]
    danger_db: Option<f64>,
    /// Print JSON (DESIGN.md §4) instead of a summary.
    #[arg(long)]
    json: bool,
    /// Write the averaged order spectrum as PNG (characteristic orders marked).
    #[arg(long, value_name = "PNG")]
    plot: Option<PathBuf>,
    /// Write the order map (orders × time, with speed) as PNG.
    #[arg(long, value_name = "PNG")]
    map: Option<PathBuf>,
    /// Write the frequency spectrum as PNG.
    #[arg(long, value_name = "PNG")]
    frequency: Option<PathBuf>,
}

/// Reduces a spectrum to at most `max_points` (keeping the largest value of each
/// group so that no line is lost) and floors it at `floor_rel` × its maximum so that
/// a log axis shows the lines rather than the numerical noise.
fn for_plot(
    amp: &[f64],
    resolution: f64,
    max_points: usize,
    floor_rel: f64,
) -> (Vec<f64>, Vec<f64>) {
    let per = amp.len().div_ceil(max_points.max(1)).max(1);
    let top = amp
        .iter()
        .copied()
        .filter(|a| a.is_finite())
        .fold(0.0f64, f64::max);
    let floor = top * floor_rel;
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for (g, chunk) in amp.chunks(per).enumerate() {
        let (i, a) = chunk
            .iter()
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |best, (i, &a)| {
                if a > best.1 { (i, a) } else { best }
            });
        xs.push((g * per + i) as f64 * resolution);
        ys.push(a.max(floor));
    }
    (xs, ys)
}

/// The speed of the record from its angle: mean |speed| over the record, and the
/// min and max of the mean speeds of 0.1 s windows [Hz].
fn speed_profile(angle: &[f64], fs: f64) -> (f64, f64, f64) {
    let chunk = ((fs * 0.1) as usize).max(2);
    let mut min = f64::INFINITY;
    let mut max = 0.0f64;
    let mut travelled = 0.0;
    for c in angle.chunks(chunk) {
        if c.len() < 2 {
            continue;
        }
        let d = (c[c.len() - 1] - c[0]).abs();
        travelled += d;
        let s = d / TAU * fs / (c.len() - 1) as f64;
        min = min.min(s);
        max = max.max(s);
    }
    let mean = travelled / TAU / (angle.len().max(2) - 1) as f64 * fs;
    (mean, min, max)
}

pub fn run(args: Args) -> Result<(), CliError> {
    if let Some(f) = args.fs
        && !(f.is_finite() && f > 0.0)
    {
        return Err(CliError::usage(format!(
            "--fs {f}: must be a finite sample rate > 0 Hz"
        )));
    }
    if !(0.0..=0.95).contains(&args.overlap) {
        return Err(CliError::usage(format!(
            "--overlap {}: allowed 0 to 0.95",
            args.overlap
        )));
    }
    let drive = match &args.drive {
        Some(p) => DriveGeometry::from_file(p)?,
        None => DriveGeometry::fca25g29(),
    };
    if !(1..=drive.discs).contains(&args.pin_fault_discs) {
        return Err(CliError::usage(format!(
            "--pin-fault-discs {}: allowed 1 to {} (the drive's discs)",
            args.pin_fault_discs, drive.discs
        )));
    }
    let orders = drive.characteristic_orders(&OrderOptions {
        pin_fault_discs: args.pin_fault_discs,
        ..OrderOptions::default()
    });
    let k = args
        .samples_per_rev
        .unwrap_or_else(|| default_samples_per_rev(&orders));
    let r = args.revs_per_block.unwrap_or_else(|| {
        default_revs_per_block(
            &orders,
            args.window.main_lobe_half_width_bins(),
            args.band_bins,
        )
    });
    if !(8..=65_536).contains(&k) || k % 2 != 0 {
        return Err(CliError::data(format!(
            "--samples-per-rev {k}: allowed an even number from 8 to 65536"
        )));
    }
    if !(1..=100_000).contains(&r) {
        return Err(CliError::data(format!(
            "--revs-per-block {r}: allowed 1 to 100000"
        )));
    }

    let rec = read_recording(&args.input, args.fs, args.channels.as_deref())?;
    let fs = rec.sample_rate_hz;
    let input = args.input.display();
    let accel = match &args.channel {
        None => &rec.accel[0],
        Some(name) => rec.accel.iter().find(|c| &c.name == name).ok_or_else(|| {
            CliError::usage(format!(
                "--channel {name}: {input} has the channels {}",
                rec.accel
                    .iter()
                    .map(|c| c.column_name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?,
    };
    // The shaft angle: encoder unless told to use the tacho (or there is no encoder).
    let use_tacho = args.tacho_ppr.is_some() || rec.angle_rad.is_none();
    let (first, angle, source) = if use_tacho {
        let tacho = rec.tacho_v.as_deref().ok_or_else(|| {
            CliError::data(format!(
                "{input}: no shaft angle: the recording has neither `angle_rad` nor `tacho_v`"
            ))
        })?;
        let ppr = args.tacho_ppr.unwrap_or(1);
        if ppr == 0 {
            return Err(CliError::usage("--tacho-ppr 0: allowed 1 or more"));
        }
        let pulses = pulse_times(tacho, fs, 0.0, None, None);
        let (first, angle) = angle_from_pulses(&pulses, ppr, fs, 0.0, rec.len())
            .map_err(|e| CliError::data(format!("{input}: column `tacho_v`: {e}")))?;
        (first, angle, "tacho")
    } else {
        let raw = rec.angle_rad.as_deref().unwrap_or(&[]);
        let unit = match args.counts_per_rev {
            Some(c) => AngleUnit::Counts {
                per_rev: c,
                modulus: c,
            },
            None => AngleUnit::Radians,
        };
        let angle = unwrap_all(raw, unit).map_err(|e| CliError::usage(e.to_string()))?;
        if args.counts_per_rev.is_some() {
            // Counts are a staircase: interpolate through the instants they change.
            let (first, smooth) = smooth_count_angle(&angle, fs, 0.0).map_err(|e| {
                CliError::data(format!("{input}: column `angle_rad` (counts): {e}"))
            })?;
            (first, smooth, "encoder")
        } else {
            (0, angle, "encoder")
        }
    };
    // Channels of one recording are equally long; guard anyway (a truncated WAV frame).
    let usable = accel.values.len().saturating_sub(first).min(angle.len());
    let angle = &angle[..usable];
    let x = &accel.values[first..first + usable];
    let (mean_hz, chunk_min, chunk_max) = speed_profile(angle, fs);
    if !(mean_hz.is_finite() && mean_hz * x.len() as f64 / fs >= 1.0) {
        return Err(CliError::data(format!(
            "{input}: the shaft angle never advances (less than one revolution in {:.3} s)",
            x.len() as f64 / fs
        )));
    }
    let revs_total = mean_hz * x.len() as f64 / fs;
    // The default R resolves the fault orders; a record too short for one such block
    // (the paper's 20 s Table 2 record at 4 Hz holds 80 revolutions, R = 87) is still
    // analysed, in one block as long as it allows, with a note. An explicit R is kept.
    let r = match args.revs_per_block {
        None if revs_total < (r + 1) as f64 && revs_total >= (MIN_FALLBACK_REVS + 1) as f64 => {
            let fit = revs_total.floor() as usize - 1;
            eprintln!(
                "cyclomon analyze: note: {input} holds {revs_total:.1} revolutions, fewer than \
                 the {r} of one block that separates the drive's closest orders; using blocks \
                 of {fit} revolutions (resolution {:.4} orders)",
                1.0 / fit as f64
            );
            fit
        }
        _ => r,
    };
    // Anti-aliasing holds down to this speed (see dsp::resample); slower stretches
    // (a stop, a reversal) are rare and short in practice.
    let min_speed = chunk_min.max(mean_hz / 8.0);
    let settings = TrackerSettings {
        min_speed_hz: min_speed,
        start_time_s: rec.start_s + first as f64 / fs,
        ..TrackerSettings::new(fs, k, r).with_overlap(args.overlap)
    };
    let averaging = match args.exp_average {
        Some(alpha) => Averaging::Exponential { alpha },
        None => Averaging::Linear,
    };
    SpectrumAverager::new(averaging).map_err(|e| CliError::usage(format!("--exp-average: {e}")))?;
    let chain = ChainSettings {
        tracker: settings,
        window: args.window,
        averaging,
        band_bins: args.band_bins,
    };
    let mut analysis =
        OrderAnalysis::new(&chain, &orders).map_err(|e| CliError::data(e.to_string()))?;
    let mut map = OrderMap::new(analysis.resolution());
    let want_map = args.map.is_some();
    for (xs, a) in x.chunks(1 << 16).zip(angle.chunks(1 << 16)) {
        analysis.push(xs, a, |b, spectrum| {
            if want_map {
                map.push(b, spectrum);
            }
        });
    }
    if analysis.blocks() == 0 {
        return Err(CliError::data(format!(
            "{input}: fewer samples than one block: the record holds {revs_total:.1} revolutions \
             of the shaft, a block needs {r} whole revolutions in one direction \
             (lower --revs-per-block)"
        )));
    }
    let (smin, smax) = analysis.speed_range_hz();
    let amp = analysis.amplitude_rms();
    let resolution = analysis.resolution();
    let enbw = analysis.enbw_bins();
    let indicators = analysis.indicators_of(&amp);
    // The record's own noise at each order, over ± half an order (at least 8 bins).
    let floor_half_width = cyclomon::dsp::analysis::floor_half_width_bins(resolution);
    let noise_floor = analysis.noise_floor_of(&amp, floor_half_width);
    let torque = match (args.torque, rec.torque_nm.as_deref()) {
        (Some(t), _) => Some(t),
        (None, Some(col)) if !col.is_empty() => Some(col.iter().sum::<f64>() / col.len() as f64),
        _ => None,
    };
    let judged = match torque {
        Some(t) => Some(judge(
            &args,
            &drive,
            chain,
            &orders,
            fs,
            mean_hz,
            t,
            &indicators,
            &noise_floor,
        )?),
        None => None,
    };
    let peaks = largest_peaks(&amp, resolution, 0.5 * resolution, args.peaks);
    let fspec = frequency_spectrum(&accel.values, fs, 1 << 18, args.window);
    let fpeaks = fspec.as_ref().map_or_else(Vec::new, |f| {
        largest_peaks(
            &f.amplitude_rms,
            f.resolution_hz,
            0.5 * f.resolution_hz,
            args.peaks,
        )
    });
    let max_order = (amp.len() - 1) as f64 * resolution;

    let mut text = String::new();
    if args.json {
        let out = json!({
            "input": {
                "file": args.input.display().to_string(),
                "samples": rec.len(),
                "sample_rate_hz": fs,
                "duration_s": rec.duration_s(),
                "angle_source": source,
                "channel": accel.column_name(),
            },
            "speed": {"mean_hz": mean_hz, "min_hz": chunk_min, "max_hz": chunk_max},
            "order_spectrum": {
                "resolution": resolution,
                "samples_per_rev": k,
                "revs_per_block": r,
                "blocks": analysis.blocks(),
                "window": args.window.as_str(),
                "overall_rms": overall_rms(&amp, enbw),
                "orders": (0..amp.len()).map(|b| b as f64 * resolution).collect::<Vec<_>>(),
                "amplitude_rms": amp,
            },
            "frequency_spectrum": {
                "resolution_hz": fspec.as_ref().map(|f| f.resolution_hz),
                "peaks": fpeaks.iter().map(|p| json!({"hz": p.position, "amplitude_rms": p.amplitude_rms})).collect::<Vec<_>>(),
            },
            "peaks": peaks.iter().map(|p| json!({"order": p.position, "amplitude_rms": p.amplitude_rms})).collect::<Vec<_>>(),
            "indicators": indicators_json(&indicators, judged.as_ref()),
        });
        let mut out = out;
        if let Some(j) = &judged {
            out["diagnosis"] =
                json!({"level": j.diagnosis.level, "suspects": j.diagnosis.suspects});
            out["calibration"] = json!({
                "id": j.calibration.id,
                "scale": j.calibration.scale.as_str(),
                "speed_hz": j.calibration.centre.speed_hz,
                "torque_nm": j.calibration.centre.torque_nm,
            });
        }
        text.push_str(&format!("{out}\n"));
    } else {
        let _ = writeln!(
            text,
            "{input}: {} samples at {fs} Hz ({:.3} s), angle from the {source}",
            rec.len(),
            rec.duration_s()
        );
        let _ = writeln!(
            text,
            "speed: mean {mean_hz:.4} Hz, blocks from {smin:.4} to {smax:.4} Hz; \
             {} blocks of {r} revolutions at {k} samples/rev (resolution {resolution:.5} orders, up to order {max_order:.1}), {} window",
            analysis.blocks(),
            args.window
        );
        let _ = writeln!(text, "largest order peaks:");
        for p in &peaks {
            let _ = writeln!(
                text,
                "  order {:>10.4}  {:>12.5e} RMS",
                p.position, p.amplitude_rms
            );
        }
        let _ = writeln!(text, "indicators (band RMS, ±{} bins):", args.band_bins);
        for (n, i) in indicators.iter().enumerate() {
            let _ = write!(
                text,
                "  {:<14} {:<14} order {:>9.4}  {:>12.5e} RMS",
                i.name, i.family, i.order, i.amplitude_rms
            );
            if let Some((t, level)) = judged
                .as_ref()
                .and_then(|j| j.limits.get(n).copied().flatten())
            {
                let _ = write!(
                    text,
                    "  alert {:>11.4e}  danger {:>11.4e}  {level}",
                    t.alert, t.danger
                );
            }
            text.push('\n');
        }
        match &judged {
            Some(j) => {
                let _ = writeln!(
                    text,
                    "diagnosis: {}{}",
                    j.diagnosis.level,
                    if j.diagnosis.suspects.is_empty() {
                        String::new()
                    } else {
                        format!(" (suspects: {})", j.diagnosis.suspects.join(", "))
                    }
                );
                let _ = writeln!(
                    text,
                    "calibration {}: healthy model at {} Hz, {} N·m, amplitudes taken in model units",
                    j.calibration.id, j.calibration.centre.speed_hz, j.calibration.centre.torque_nm
                );
            }
            None => {
                let _ = writeln!(
                    text,
                    "note: no torque (give --torque NM or a torque_nm column): no thresholds or levels"
                );
            }
        }
        if let Some(f) = &fspec {
            let _ = writeln!(
                text,
                "largest frequency peaks ({:.4} Hz resolution):",
                f.resolution_hz
            );
            for p in fpeaks.iter().take(5) {
                let _ = writeln!(
                    text,
                    "  {:>10.3} Hz  {:>12.5e} RMS",
                    p.position, p.amplitude_rms
                );
            }
        }
    }

    super::emit(&text)?;

    let markers: Vec<Marker> = {
        let mut m: Vec<Marker> = Vec::new();
        for o in &orders {
            match m.iter_mut().find(|x| (x.x - o.order).abs() < 1e-9) {
                Some(x) => x.label = format!("{}/{}", x.label, o.name),
                None => m.push(Marker {
                    x: o.order,
                    label: o.name.clone(),
                }),
            }
        }
        // Keep labels apart: a marker within 2 % of the range of a labelled one
        // keeps its line but loses its label.
        m.sort_by(|a, b| a.x.total_cmp(&b.x));
        let mut last = f64::NEG_INFINITY;
        for x in &mut m {
            if x.x - last < 0.02 * max_order {
                x.label.clear();
            } else {
                last = x.x;
            }
        }
        m
    };
    if let Some(path) = &args.plot {
        let mut chart = Chart::new(
            format!(
                "Order spectrum ({} blocks of {r} rev, {} window, mean speed {mean_hz:.2} Hz)",
                analysis.blocks(),
                args.window
            ),
            "order [cycles per input revolution]",
            "amplitude [RMS, input units]",
        )
        .series(
            "",
            for_plot(&amp, resolution, 2400, 1e-6).0,
            for_plot(&amp, resolution, 2400, 1e-6).1,
            SeriesStyle::Stems,
        );
        chart.y_log = true;
        chart.markers = markers.clone();
        write_chart(path, &chart)?;
    }
    if let Some(path) = &args.map {
        write_order_map(
            path,
            &map,
            max_order,
            &markers,
            &format!(
                "Order map of {} (amplitude RMS, dB re maximum)",
                args.input.display()
            ),
            60.0,
        )?;
    }
    if let Some(path) = &args.frequency {
        let f = fspec.as_ref().ok_or_else(|| {
            CliError::data(format!("{input}: too short for a frequency spectrum"))
        })?;
        let mut chart = Chart::new(
            format!(
                "Frequency spectrum ({} segments, {:.4} Hz resolution)",
                f.segments, f.resolution_hz
            ),
            "frequency [Hz]",
            "amplitude [RMS, input units]",
        )
        .series(
            "",
            for_plot(&f.amplitude_rms, f.resolution_hz, 2400, 1e-6).0,
            for_plot(&f.amplitude_rms, f.resolution_hz, 2400, 1e-6).1,
            SeriesStyle::Stems,
        );
        chart.y_log = true;
        chart.markers = markers
            .iter()
            .map(|m| Marker {
                x: m.x * mean_hz,
                label: m.label.clone(),
            })
            .filter(|m| m.x <= 0.5 * fs)
            .collect();
        write_chart(path, &chart)?;
    }
    Ok(())
}

/// The shortest block the default falls back to for a short record [revolutions].
const MIN_FALLBACK_REVS: usize = 8;

/// The calibration a record was judged against, and the judgement.
struct Judged {
    calibration: Calibration,
    /// Per indicator (in order): its limits and level, `None` without limits.
    limits: Vec<Option<(Thresholds, Level)>>,
    /// Per indicator (in order): the model baseline and the record's noise floor.
    baselines: Vec<(f64, f64)>,
    diagnosis: Diagnosis,
}

/// The level of a value against its limits, as the daemon's alarm state raises it
/// (strictly over a limit).
fn level_of(value: f64, t: Thresholds) -> Level {
    if !value.is_finite() {
        Level::NotOk
    } else if value > t.danger {
        Level::Danger
    } else if value > t.alert {
        Level::Alert
    } else {
        Level::Ok
    }
}

/// Calibrates the bin of (mean speed, torque) with the healthy model analysed by the
/// same chain, and judges the indicators against it.
#[allow(clippy::too_many_arguments)]
fn judge(
    args: &Args,
    drive: &DriveGeometry,
    chain: ChainSettings,
    orders: &[cyclomon::drive::orders::CharacteristicOrder],
    fs: f64,
    mean_hz: f64,
    torque: f64,
    indicators: &[IndicatorValue],
    noise_floor: &[f64],
) -> Result<Judged, CliError> {
    if !torque.is_finite() {
        return Err(CliError::usage(format!(
            "--torque {torque}: allowed a finite torque in N·m"
        )));
    }
    let daemon = Settings::defaults().map_err(|e| CliError::runtime(e.to_string()))?;
    let th = &daemon.thresholds;
    let alert = match args.alert_db {
        Some(db) => Factor::Db(db),
        None => Factor::Ratio(th.alert_factor),
    };
    let danger = match args.danger_db {
        Some(db) => Factor::Db(db),
        None => Factor::Ratio(th.danger_factor),
    };
    let factors = ThresholdFactors::new(alert, danger)
        .map_err(|e| CliError::usage(format!("--alert-db/--danger-db: {e}")))?;
    let bins = BinSpec {
        speed_band_hz: th.speed_bin_hz,
        torque_band_nm: th.torque_bin_nm,
        ..BinSpec::default()
    };
    let cfg = CacheConfig {
        bins,
        factors,
        ..CacheConfig::new(
            cyclomon::monitor::calibration::drive_slug(&drive.name),
            orders.iter().map(|o| o.name.clone()).collect(),
        )
    };
    let mut cache = CalibrationCache::new(cfg).map_err(|e| CliError::usage(e.to_string()))?;
    let point = OperatingPoint::new(mean_hz, torque);
    let bin = bins.bin_of(&point).ok_or_else(|| {
        CliError::data(format!(
            "operating point {mean_hz} Hz, {torque} N·m is outside every bin"
        ))
    })?;
    // Lines closer than half a bin cannot be told apart (monitor::diagnosis).
    let resolution = 1.0 / chain.tracker.revs_per_block.max(1) as f64;
    let source = ModelBaseline::new(
        drive.clone(),
        SimConfig {
            fs_hz: fs,
            snr_db: None,
            ..SimConfig::table2()
        },
        chain,
        orders.to_vec(),
    );
    let job = match cache.request(bin) {
        Lookup::Start(job) => job,
        _ => {
            return Err(CliError::runtime(
                "calibration cache: a new cache had the bin",
            ));
        }
    };
    cache
        .complete(job.run(&source))
        .map_err(|e| CliError::data(format!("torque {torque} N·m: {e}")))?;
    let calibration = cache
        .get(&bin)
        .cloned()
        .ok_or_else(|| CliError::runtime("calibration cache: no calibration after completing"))?;
    // The limits stand on the healthy amplitude the record should show: the model's
    // line plus the record's own noise in the band (power sum). A fault order that
    // the healthy model leaves empty would otherwise get limits below the noise and
    // alarm on a healthy drive (docs/calibration.md).
    let baselines: Vec<(f64, f64)> = indicators
        .iter()
        .zip(noise_floor)
        .map(|(i, &floor)| {
            let model = calibration
                .baselines
                .iter()
                .find(|(n, _)| *n == i.name)
                .map_or(f64::NAN, |(_, b)| *b);
            (model, floor)
        })
        .collect();
    let limits: Vec<Option<(Thresholds, Level)>> = indicators
        .iter()
        .zip(&baselines)
        .map(|(i, &(model, floor))| {
            let floor = if floor.is_finite() { floor } else { 0.0 };
            Thresholds::from_baseline(model.hypot(floor), &factors)
                .map(|t| (t, level_of(i.amplitude_rms, t)))
        })
        .collect();
    let levels: Vec<Level> = limits
        .iter()
        .map(|l| l.map_or(Level::NotOk, |(_, level)| level))
        .collect();
    let tolerance = DEFAULT_TOLERANCE.max(0.5 * resolution);
    let diagnosis = diagnose_orders(orders, &levels, tolerance);
    Ok(Judged {
        calibration,
        limits,
        baselines,
        diagnosis,
    })
}

/// `indicators[]` of DESIGN.md §4, with `alert`, `danger` and `level` when judged.
fn indicators_json(indicators: &[IndicatorValue], judged: Option<&Judged>) -> serde_json::Value {
    let list = indicators
        .iter()
        .enumerate()
        .map(|(n, i)| {
            let mut v = json!(i);
            if let Some(j) = judged {
                if let Some((t, level)) = j.limits.get(n).copied().flatten() {
                    v["alert"] = json!(t.alert);
                    v["danger"] = json!(t.danger);
                    v["level"] = json!(level);
                }
                if let Some(&(model, floor)) = j.baselines.get(n) {
                    v["model_baseline"] = json!(model);
                    v["noise_floor"] = json!(floor);
                }
            }
            v
        })
        .collect();
    serde_json::Value::Array(list)
}
