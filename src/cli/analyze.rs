//! `cyclomon analyze`: offline order analysis of a recording (CSV or WAV).
//!
//! Drives the streaming core of `cyclomon::dsp` over the file: angle (encoder or
//! tacho) → angular resampling → blocks of R revolutions → order spectra (averaged)
//! → peaks and indicators at the drive's characteristic orders; plus a Welch
//! frequency spectrum. Prints a summary, or the JSON of DESIGN.md §4 with `--json`
//! (the threshold-dependent keys `alert`, `danger`, `level`, `diagnosis` come with
//! the monitor).

use std::f64::consts::TAU;
use std::fmt::Write as _;
use std::path::PathBuf;

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::OrderOptions;
use cyclomon::dsp::angle::{AngleUnit, unwrap_all};
use cyclomon::dsp::frequency::frequency_spectrum;
use cyclomon::dsp::indicators::{IndicatorBank, overall_rms};
use cyclomon::dsp::ordermap::OrderMap;
use cyclomon::dsp::peaks::largest_peaks;
use cyclomon::dsp::plan::{default_revs_per_block, default_samples_per_rev};
use cyclomon::dsp::spectrum::{Averaging, OrderSpectrumAnalyzer, SpectrumAverager};
use cyclomon::dsp::tacho::{angle_from_pulses, pulse_times, smooth_count_angle};
use cyclomon::dsp::tracker::{OrderTracker, TrackerSettings};
use cyclomon::dsp::window::WindowKind;
use cyclomon::error::CliError;
use cyclomon::io::heatmap::write_order_map;
use cyclomon::io::plot::{Chart, Marker, SeriesStyle, write_chart};
use cyclomon::io::read::read_recording;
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
    let orders = drive.characteristic_orders(&OrderOptions::default());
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
    // Anti-aliasing holds down to this speed (see dsp::resample); slower stretches
    // (a stop, a reversal) are rare and short in practice.
    let min_speed = chunk_min.max(mean_hz / 8.0);
    let settings = TrackerSettings {
        min_speed_hz: min_speed,
        start_time_s: rec.start_s + first as f64 / fs,
        ..TrackerSettings::new(fs, k, r).with_overlap(args.overlap)
    };
    let mut tracker = OrderTracker::new(settings).map_err(|e| CliError::data(e.to_string()))?;
    let mut analyzer =
        OrderSpectrumAnalyzer::new(k, r, args.window).map_err(|e| CliError::data(e.to_string()))?;
    let mut averager = SpectrumAverager::new(match args.exp_average {
        Some(alpha) => Averaging::Exponential { alpha },
        None => Averaging::Linear,
    })
    .map_err(|e| CliError::usage(format!("--exp-average: {e}")))?;
    let mut map = OrderMap::new(analyzer.resolution());
    let mut blocks = Vec::new();
    let mut spectrum = Vec::new();
    let (mut smin, mut smax) = (f64::INFINITY, 0.0f64);
    for (xs, a) in x.chunks(1 << 16).zip(angle.chunks(1 << 16)) {
        tracker.push(xs, a, &mut blocks);
        for b in &blocks {
            analyzer.process(&b.samples, &mut spectrum);
            averager.add(&spectrum);
            smin = smin.min(b.speed.min_hz);
            smax = smax.max(b.speed.max_hz);
            if args.map.is_some() {
                map.push(b, &spectrum);
            }
        }
        tracker.recycle(blocks.drain(..));
    }
    if averager.count() == 0 {
        return Err(CliError::data(format!(
            "{input}: fewer samples than one block: the record holds {revs_total:.1} revolutions \
             of the shaft, a block needs {r} whole revolutions in one direction \
             (lower --revs-per-block)"
        )));
    }
    let amp = averager.amplitude_rms();
    let resolution = analyzer.resolution();
    let enbw = analyzer.window().enbw_bins();
    let bank = IndicatorBank::new(orders.clone(), args.band_bins, resolution, enbw);
    let mut indicators = Vec::new();
    bank.compute(&amp, &mut indicators);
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
                "blocks": averager.count(),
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
            "indicators": indicators,
        });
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
            averager.count(),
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
        for i in &indicators {
            let _ = writeln!(
                text,
                "  {:<14} {:<14} order {:>9.4}  {:>12.5e} RMS",
                i.name, i.family, i.order, i.amplitude_rms
            );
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
                averager.count(),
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
