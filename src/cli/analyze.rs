//! `cyclomon analyze`: a recording (CSV, WAV, MATLAB MAT or NI TDMS) through the daemon's own pipeline.
//!
//! The recording is cut into the batches its sensors would have sent (0.1 s each,
//! [`cyclomon::pipeline::feed`]) and fed to a [`MachinePipeline`] built from the daemon's
//! configuration: the embedded default (`configs/cyclomon.toml`) or `--config FILE`
//! (`--machine ID` picks the machine; flags override single values). Every block is
//! judged as the daemon judges it — angle (encoder or tacho) → angular resampling →
//! order spectrum → indicators → model-calibrated limits → alarm state — and appears in
//! `--json`'s `blocks` with its values, limits and level; a calibration runs as soon as a
//! block asks for it (in the daemon it runs on another thread, so the first block of a
//! bin is judged without limits in both).
//!
//! The record as a whole: the linear average of all block spectra (peaks, the averaged
//! order spectrum, plots) and its indicators, judged by the same rule
//! ([`cyclomon::monitor::Calibration::limits_with_floor`], strictly over a limit)
//! against the calibration of the record's mean speed and torque; plus a Welch frequency
//! spectrum. Prints a summary, or JSON (docs/reference.md §4) with `--json`.
//!
//! Without a torque (`--torque`, or a `torque_nm` column fed as the machine's torque
//! stream) nothing is calibrated: no limits, no levels.

use std::f64::consts::TAU;
use std::fmt::Write as _;
use std::ops::Bound::{Excluded, Included, Unbounded};
use std::path::{Path, PathBuf};

use cyclomon::drive::families::FamilyPlan;
use cyclomon::drive::orders::{CharacteristicOrder, IndicatorKind, OrderOptions};
use cyclomon::drive::{DriveGeometry, FaultKind};
use cyclomon::dsp::angle::{AngleUnit, unwrap_all};
use cyclomon::dsp::frequency::frequency_spectrum;
use cyclomon::dsp::indicators::{IndicatorBank, IndicatorValue, overall_rms};
use cyclomon::dsp::ordermap::{OrderMap, OrderMapRow};
use cyclomon::dsp::ordertrack::{OrderTracks, order_tracks, unresolved_pairs};
use cyclomon::dsp::peaks::largest_peaks;
use cyclomon::dsp::rpmmap::rpm_freq_map;
use cyclomon::dsp::spectrum::{Averaging, SpectrumAverager};
use cyclomon::dsp::tacho::{angle_from_pulses, pulse_times, smooth_count_angle};
use cyclomon::dsp::tacholess::{TacholessEstimate, TacholessSettings, estimate_angle};
use cyclomon::dsp::tracker::SpeedStats;
use cyclomon::dsp::window::{Window, WindowKind};
use cyclomon::error::CliError;
use cyclomon::io::heatmap::{write_order_map, write_rpm_map};
use cyclomon::io::plot::{Chart, Marker, SeriesStyle, write_chart, write_panels};
use cyclomon::io::read::read_recording_with;
use cyclomon::io::recording::{AccelChannel, Recording};
use cyclomon::model::simulator::FaultSpec;
use cyclomon::monitor::diagnosis::{
    FamilyReading, Finding, Synchronous, confirm_by_synchronous_average, diagnose_components,
    located_account,
};
use cyclomon::monitor::efficiency::{EfficiencyEstimate, EfficiencySettings};
use cyclomon::monitor::localise::{LocaliseSettings, check_pin_offset, event_angles};
use cyclomon::monitor::{
    Calibration, CalibrationFile, Level, LimitSource, OperatingPoint, ScaleMode, Thresholds,
};
use cyclomon::pipeline::feed::MAX_TACHO_PPR;
use cyclomon::pipeline::localisation::{
    FamilyResult, LocalisationReport, LocalisationSettings, RecordAverages, average_record,
    localise_record, periods,
};
use cyclomon::pipeline::offline;
use cyclomon::pipeline::{
    AngleSource, BlockRecord, MachinePipeline, MachineSettings, PipelineSettings, TorqueSource,
};
use cyclomon::service::config::{self, Settings};
use cyclomon::service::convert::indicator_set;
use cyclomon::service::proto::BlockJson;
use serde_json::json;

use super::flags;
use super::progress::Progress;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Recording: CSV (docs/reference.md §3), WAV, MATLAB MAT (level 5, `.mat`) or NI TDMS (`.tdms`).
    #[arg(long, value_name = "FILE")]
    input: PathBuf,
    /// The daemon's configuration to judge by (default: the embedded one,
    /// configs/cyclomon.toml); `CYCLOMON__SECTION__KEY` variables apply as for `run`.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The configured machine to judge as (default: the only one, or the default's `drive1`).
    #[arg(long, value_name = "ID")]
    machine: Option<String>,
    /// Drive description (TOML); default: the machine's (the embedded FCA 25 G29 of the
    /// paper's Table 1 for the default configuration).
    #[arg(long, value_name = "FILE")]
    drive: Option<PathBuf>,
    /// Sample rate [Hz]; default: derived from `time_s` (CSV) or the WAV header.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "HZ",
        value_parser = flags::real(Excluded(0.0), Unbounded)
    )]
    fs: Option<f64>,
    /// K, samples per revolution (even, 8–65536); default: the configuration's
    /// `analysis.samples_per_rev` (512).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "K",
        value_parser = flags::even(8, 65_536)
    )]
    samples_per_rev: Option<usize>,
    /// R, revolutions per block (1–100000); default: the configuration's
    /// `analysis.revs_per_block` (87, which resolves the drive's closest orders).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "R",
        value_parser = flags::int::<usize>(1, 100_000)
    )]
    revs_per_block: Option<usize>,
    /// Use the `tacho_v` channel with N pulses per revolution (default when there is no `angle_rad`).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "N",
        value_parser = flags::int::<u32>(1, MAX_TACHO_PPR as u64)
    )]
    tacho_ppr: Option<u32>,
    /// The angle column holds encoder counts, N per revolution (wrapping every N counts).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "N",
        value_parser = flags::real(Included(1.0), Unbounded)
    )]
    counts_per_rev: Option<f64>,
    #[command(flatten)]
    tacholess: flags::TacholessArgs,
    /// WAV channel map, e.g. `accel,angle` (names: accel, accel_<ch>, angle, tacho, torque, -).
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    channels: Option<Vec<String>>,
    #[command(flatten)]
    layout: flags::CsvLayoutArgs,
    /// Acceleration channel to analyse (the `<ch>` of `accel_<ch>_m_s2`); default: the first.
    #[arg(long, value_name = "NAME")]
    channel: Option<String>,
    /// Window: hann, flattop or rectangular; default: the configuration's `analysis.window` (hann).
    #[arg(long)]
    window: Option<WindowKind>,
    /// Block overlap, 0 to 0.95; default: the configuration's `analysis.overlap` (0.5).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_parser = flags::real(Included(0.0), Included(0.95))
    )]
    overlap: Option<f64>,
    /// Weight of the newest block in the exponential average each block is judged on
    /// (0 < α ≤ 1, 1: none); default: the configuration's `analysis.average_alpha` (0.5).
    /// The record's summary spectrum is always the linear average of all blocks.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "ALPHA",
        value_parser = flags::real(Excluded(0.0), Included(1.0))
    )]
    exp_average: Option<f64>,
    /// Indicator band: ± this many bins around each characteristic order; default: the
    /// configuration's `analysis.band_bins` (1); 0 to 16.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "BINS",
        value_parser = flags::int::<usize>(0, 16)
    )]
    band_bins: Option<usize>,
    /// Number of peaks to report.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "N",
        default_value_t = 10,
        value_parser = flags::int::<usize>(0, 10_000)
    )]
    peaks: usize,
    /// Discs a housing-pin fault is assumed to span: its indicator sits at this order
    /// (1: on the rotation line; 3 on the FCA25: on `rotation_3`); default: the
    /// machine's `pin_fault_discs` (1).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "N",
        value_parser = flags::int::<u32>(1, 1_000)
    )]
    pin_fault_discs: Option<u32>,
    /// The resonance [Hz] the envelope indicators demodulate around (the band
    /// f_n/speed ± H orders); default: the machine's `resonance_hz`, else the model's f_n.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "HZ",
        value_parser = flags::real(Excluded(0.0), Included(1e6))
    )]
    resonance_hz: Option<f64>,
    /// Input torque [N·m] for the model-calibrated thresholds; default: the `torque_nm`
    /// column, fed as the machine's torque stream (without either, no thresholds).
    #[arg(long, value_name = "NM", allow_negative_numbers = true, value_parser = flags::finite())]
    torque: Option<f64>,
    /// Output load [N·m] of the drive: measure its efficiency per block from the
    /// `torque_nm` column (the input torque) against the model's η, as the indicator
    /// `efficiency` (its drop in points); the limits are the configured machine's
    /// `efficiency` table, else 3 and 6 points. Default: the configured machine's
    /// `efficiency.output_torque_nm`, else no efficiency.
    #[arg(
        long,
        value_name = "NM",
        allow_negative_numbers = true,
        value_parser = flags::real(Excluded(0.0), Included(1e7))
    )]
    output_torque: Option<f64>,
    /// Alert limit = healthy baseline + this many amplitude dB; default: the
    /// configuration's `thresholds.alert` (3 dB); 0 < DB ≤ 60.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "DB",
        value_parser = flags::real(Excluded(0.0), Included(60.0))
    )]
    alert_db: Option<f64>,
    /// Danger limit = healthy baseline + this many amplitude dB; default: the
    /// configuration's `thresholds.danger` (12 dB); 0 < DB ≤ 60.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "DB",
        value_parser = flags::real(Excluded(0.0), Included(60.0))
    )]
    danger_db: Option<f64>,
    /// Judge against a calibration file made by `cyclomon calibrate` (its analysis
    /// settings apply; a bin it does not cover is not judged).
    #[arg(long, value_name = "FILE")]
    calibration: Option<PathBuf>,
    /// Print JSON (docs/reference.md §4) instead of a summary.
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
    /// Locate the damaged pin, lobe and roller from synchronous averages in the angle
    /// domain (docs/localisation.md): `localisation` in the JSON and the summary. Implied
    /// by --tsa-reference, --tsa-png and --pin-offset-deg.
    #[arg(long)]
    localise: bool,
    /// Encoder angle [deg] at which disc 1's eccentricity points at housing pin 1, the
    /// reference the located pin, lobe and roller are counted from (−360 < DEG < 360);
    /// default: the machine's `pin_offset_deg` (0, the simulator's).
    #[arg(long, value_name = "DEG", allow_negative_numbers = true, value_parser = flags::finite())]
    pin_offset_deg: Option<f64>,
    /// A healthy recording at the same speed profile (same columns): its synchronous
    /// averages are the healthy ones the record's are compared with. Without it, the
    /// lobe and roller families are compared with the part of their own average that
    /// repeats every revolution, and the pin family is not tested.
    #[arg(long, value_name = "FILE")]
    tsa_reference: Option<PathBuf>,
    /// False-alarm probability of each family's synchronous-average residual test
    /// (0 < P < 0.5).
    #[arg(
        long,
        value_name = "P",
        default_value_t = 1e-3,
        value_parser = flags::real(Excluded(0.0), Excluded(0.5))
    )]
    tsa_false_alarm: f64,
    /// Write each tested family's synchronous average and residual as PNG, the located
    /// part's events marked.
    #[arg(long, value_name = "PNG")]
    tsa_png: Option<PathBuf>,
    /// Write the input-shaft speed against time as PNG (for --tacholess, with its
    /// uncertainty band).
    #[arg(long, value_name = "PNG")]
    speed_png: Option<PathBuf>,
    /// Order range of --plot, --map and --rpm-map's order lines, `LO:HI` (default: all).
    #[arg(long, value_name = "LO:HI", value_parser = flags::span())]
    orders: Option<(f64, f64)>,
    /// Frequency range [Hz] of --frequency and --rpm-map, `LO:HI` (default: 0 to fs/2).
    #[arg(long, value_name = "LO:HI", value_parser = flags::span())]
    freq: Option<(f64, f64)>,
    /// Amplitudes of --plot, --frequency and --track-png in dB re 1 (of the sensor's
    /// unit, RMS) on a linear axis, instead of a logarithmic axis.
    #[arg(long)]
    db: bool,
    /// Orders to track against time and speed (MATLAB `ordertrack`): numbers, or the
    /// drive's characteristic orders by name, e.g. `1,30,mesh_1`; in --json as `tracks`.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    track: Option<Vec<String>>,
    /// With --track: revolutions of shaft travel per frame (default 8: the frames
    /// separate orders 2/8 = 0.25 apart); frames hop by half.
    #[arg(
        long,
        requires = "track",
        allow_negative_numbers = true,
        value_name = "N",
        value_parser = flags::real(Included(1.0), Included(100_000.0))
    )]
    track_revs: Option<f64>,
    /// With --track: write the tracks as PNG, amplitude against time and against speed.
    #[arg(long, value_name = "PNG", requires = "track")]
    track_png: Option<PathBuf>,
    /// Write the frequency × speed map (MATLAB `rpmfreqmap`) as PNG, with the drive's
    /// characteristic orders as lines f = order × speed.
    #[arg(long, value_name = "PNG")]
    rpm_map: Option<PathBuf>,
}

/// Revolutions per order-track frame by default.
const TRACK_REVS: f64 = 8.0;

/// The orders of `--track`: numbers or characteristic order names.
fn track_orders(list: &[String], orders: &[CharacteristicOrder]) -> Result<Vec<f64>, CliError> {
    list.iter()
        .map(|item| {
            let t = item.trim();
            if let Ok(v) = t.parse::<f64>() {
                return if v.is_finite() && v > 0.0 {
                    Ok(v)
                } else {
                    Err(CliError::usage(format!(
                        "--track `{t}`: an order is a positive number"
                    )))
                };
            }
            orders
                .iter()
                .find(|o| o.name == t)
                .map(|o| o.order)
                .ok_or_else(|| {
                    CliError::usage(format!(
                        "--track `{t}`: neither a number nor one of the drive's orders ({})",
                        orders
                            .iter()
                            .map(|o| o.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ))
                })
        })
        .collect()
}

/// Frame length of the frequency × speed map: about fs/4096 Hz resolution, shorter
/// for a short record (at least 8 frames), a power of two from 256.
fn rpm_segment(samples: usize) -> usize {
    let mut n = 4096;
    while n > 256 && samples < 8 * n {
        n /= 2;
    }
    n
}

/// `tracks` of analyze's JSON (docs/reference.md §4).
fn tracks_json(t: &OrderTracks) -> serde_json::Value {
    let num = |x: f64| if x.is_finite() { json!(x) } else { json!(null) };
    json!({
        "revs_per_frame": t.revs_per_frame,
        "resolution": t.resolution(),
        "orders": t.orders,
        "frames": t.frames.iter().map(|f| json!({
            "time_s": f.time_s,
            "start_s": f.start_s,
            "end_s": f.end_s,
            "speed_hz": f.speed_hz,
            "reversing": f.reversing,
            "amplitude_rms": f.amplitude_rms.iter().map(|&a| num(a)).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    })
}

/// The plotted amplitudes: as they are for a log axis, or in dB re 1 with `--db`.
fn to_axis(y: Vec<f64>, db: bool) -> Vec<f64> {
    if db {
        y.into_iter()
            .map(|v| if v > 0.0 { 20.0 * v.log10() } else { f64::NAN })
            .collect()
    } else {
        y
    }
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
/// min and max of the mean speeds of 0.1 s windows [Hz]. The windows share their end
/// samples, so every sample step belongs to exactly one window and the mean is their
/// length-weighted average: min ≤ mean ≤ max always (issue 12: a constant 10 Hz record
/// once gave a mean of 9.98 below its min of 10.0, the steps between windows lost).
fn speed_profile(angle: &[f64], fs: f64) -> (f64, f64, f64) {
    let chunk = ((fs * 0.1) as usize).max(1);
    let n = angle.len();
    let mut min = f64::INFINITY;
    let mut max = 0.0f64;
    let mut travelled = 0.0;
    let mut start = 0;
    while start + 1 < n {
        let end = (start + chunk).min(n - 1);
        let d = (angle[end] - angle[start]).abs();
        travelled += d;
        let s = d / TAU * fs / (end - start) as f64;
        min = min.min(s);
        max = max.max(s);
        start = end;
    }
    let mean = travelled / TAU / (n.max(2) - 1) as f64 * fs;
    (mean, min, max)
}

/// The shortest block the default falls back to for a short record [revolutions].
const MIN_FALLBACK_REVS: usize = 8;

/// The machine of the configuration to judge as.
fn machine_of<'a>(settings: &'a Settings, args: &Args) -> Result<&'a MachineSettings, CliError> {
    let ids = || {
        settings
            .machines
            .iter()
            .map(|m| m.id.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match &args.machine {
        Some(id) => settings.machine(id).ok_or_else(|| {
            CliError::usage(format!(
                "--machine {id}: the configuration has the machines {}",
                ids()
            ))
        }),
        None if settings.machines.len() == 1 || args.config.is_none() => settings
            .machines
            .first()
            .ok_or_else(|| CliError::usage("the configuration has no [machines.*] to judge as")),
        None => Err(CliError::usage(format!(
            "--config has {} machines ({}): name one with --machine ID",
            settings.machines.len(),
            ids()
        ))),
    }
}

/// The record as the pipeline is fed it: one accelerometer channel, the shaft angle in
/// radians (or the tacho), the torque stream if any.
pub(crate) struct Feed {
    pub(crate) recording: Recording,
    pub(crate) tacho_ppr: Option<u32>,
    pub(crate) torque_stream: bool,
    /// The shaft angle fed [rad] for a tacho record (from its pulses); empty where the
    /// recording fed carries it as `angle_rad` (one copy, not two): read it with
    /// [`Feed::angle`].
    angle: Vec<f64>,
    /// The recording's sample that `angle[0]` belongs to (the first tacho pulse, …).
    pub(crate) first: usize,
    /// Samples fed, and the speed profile of the angle (from the tacho's pulses for a
    /// tacho record): mean, min and max [Hz] ([`speed_profile`]).
    pub(crate) samples: usize,
    pub(crate) speed: (f64, f64, f64),
    pub(crate) source: &'static str,
    /// The tacholess estimate the angle came from (with `--tacholess`).
    pub(crate) tacholess: Option<(TacholessSettings, TacholessEstimate)>,
}

impl Feed {
    /// The shaft angle fed [rad].
    pub(crate) fn angle(&self) -> &[f64] {
        self.recording.angle_rad.as_deref().unwrap_or(&self.angle)
    }
}

#[allow(clippy::too_many_arguments)]
pub(crate) fn prepare(
    input_path: &Path,
    tacho_ppr: Option<u32>,
    counts_per_rev: Option<f64>,
    counted_column: bool,
    rec: &Recording,
    accel: &AccelChannel,
    torque_stream: bool,
    tacholess: Option<TacholessSettings>,
) -> Result<Feed, CliError> {
    let angle = (tacho_ppr, counts_per_rev, counted_column, tacholess);
    prepare_from(input_path, angle, rec, accel, torque_stream, true).map(|(feed, _)| feed)
}

/// [`prepare`], taking the vibration (channel `channel` of `rec`) and the torque columns
/// out of `rec` instead of copying them when the feed starts at sample 0 and holds every
/// sample (an encoder record: the common case), so the record stays in memory once.
/// Says whether it took them: then `rec.accel[channel].values` is empty (and
/// `rec.torque_nm` `None` with the torque stream), and the feed holds them.
#[allow(clippy::too_many_arguments)]
fn prepare_taking(
    input_path: &Path,
    tacho_ppr: Option<u32>,
    counts_per_rev: Option<f64>,
    counted_column: bool,
    rec: &mut Recording,
    channel: usize,
    torque_stream: bool,
    tacholess: Option<TacholessSettings>,
) -> Result<(Feed, bool), CliError> {
    let angle = (tacho_ppr, counts_per_rev, counted_column, tacholess);
    let (mut feed, whole) = prepare_from(
        input_path,
        angle,
        rec,
        &rec.accel[channel],
        torque_stream,
        false,
    )?;
    if whole {
        feed.recording.accel[0].values = std::mem::take(&mut rec.accel[channel].values);
        if torque_stream {
            feed.recording.torque_nm = rec.torque_nm.take();
        }
    }
    Ok((feed, whole))
}

/// [`prepare`]; with `copy_whole` false, a feed of every sample from sample 0 on is
/// returned without its vibration and torque columns (empty) and `true`, for the caller
/// to move them in ([`prepare_taking`]).
fn prepare_from(
    input_path: &Path,
    (tacho_ppr, counts_per_rev, counted_column, tacholess): (
        Option<u32>,
        Option<f64>,
        bool,
        Option<TacholessSettings>,
    ),
    rec: &Recording,
    accel: &AccelChannel,
    torque_stream: bool,
    copy_whole: bool,
) -> Result<(Feed, bool), CliError> {
    let fs = rec.sample_rate_hz;
    let input = input_path.display();
    let use_tacho = tacholess.is_none() && (tacho_ppr.is_some() || rec.angle_rad.is_none());
    let mut estimate = None;
    let (first, angle, is_encoder, source) = if let Some(t) = tacholess {
        let e = estimate_angle(&accel.values, fs, &t).map_err(|e| {
            CliError::data(format!(
                "{input}: --tacholess on column `{}`: {e}",
                accel.column_name()
            ))
        })?;
        for w in &e.warnings {
            eprintln!("cyclomon: warning: {input}: --tacholess: {w}");
        }
        let angle = e.angle_rad.clone();
        estimate = Some((t, e));
        (0, angle, true, "tacholess")
    } else if use_tacho {
        let tacho = rec.tacho_v.as_deref().ok_or_else(|| {
            CliError::data(format!(
                "{input}: no shaft angle: the recording has neither `angle_rad` nor `tacho_v` \
                 (without either, estimate it with --tacholess --speed-hint HZ)"
            ))
        })?;
        let ppr = tacho_ppr.unwrap_or(1);
        let pulses = pulse_times(tacho, fs, 0.0, None, None);
        let (first, angle) = angle_from_pulses(&pulses, ppr, fs, 0.0, rec.len())
            .map_err(|e| CliError::data(format!("{input}: column `tacho_v`: {e}")))?;
        (first, angle, false, "tacho")
    } else {
        let raw = rec.angle_rad.as_deref().unwrap_or(&[]);
        let unit = match counts_per_rev {
            Some(c) => AngleUnit::Counts {
                per_rev: c,
                modulus: c,
            },
            None => AngleUnit::Radians,
        };
        let angle = unwrap_all(raw, unit).map_err(|e| CliError::usage(e.to_string()))?;
        // A column mapped as `counts:N` was read as radians, but is a staircase too.
        if counts_per_rev.is_some() || counted_column {
            // Counts are a staircase: interpolate through the instants they change.
            let (first, smooth) = smooth_count_angle(&angle, fs, 0.0).map_err(|e| {
                CliError::data(format!("{input}: column `angle_rad` (counts): {e}"))
            })?;
            (first, smooth, true, "encoder")
        } else {
            (0, angle, true, "encoder")
        }
    };
    // Channels of one recording are equally long; guard anyway (a truncated WAV frame).
    let usable = accel.values.len().saturating_sub(first).min(angle.len());
    let mut angle = angle;
    angle.truncate(usable);
    let speed = speed_profile(&angle, fs);
    // Every sample from sample 0 on, in columns of one length: the caller may move them.
    let whole = !copy_whole
        && first == 0
        && usable == accel.values.len()
        && rec.torque_nm.as_ref().is_none_or(|t| t.len() == usable);
    let cut = |v: &[f64]| v[first..first + usable].to_vec();
    let recording = Recording {
        sample_rate_hz: fs,
        start_s: rec.start_s + first as f64 / fs,
        accel: vec![AccelChannel {
            name: accel.name.clone(),
            values: if whole {
                Vec::new()
            } else {
                cut(&accel.values)
            },
        }],
        angle_rad: None,
        tacho_v: if use_tacho {
            rec.tacho_v.as_deref().map(cut)
        } else {
            None
        },
        torque_nm: if torque_stream && !whole {
            rec.torque_nm.as_deref().map(cut)
        } else {
            None
        },
    };
    let mut recording = recording;
    let angle = if is_encoder {
        recording.angle_rad = Some(angle);
        Vec::new()
    } else {
        angle
    };
    let feed = Feed {
        recording,
        tacho_ppr: use_tacho.then(|| tacho_ppr.unwrap_or(1)),
        torque_stream,
        angle,
        first,
        samples: usable,
        speed,
        source,
        tacholess: estimate,
    };
    Ok((feed, whole))
}

/// The speed against time from an unwrapped angle [rad]: mean speed over windows of
/// 0.1 s (signed: a reversal shows as negative), at the windows' centres [s].
fn speed_against_time(angle: &[f64], fs: f64, start_s: f64) -> (Vec<f64>, Vec<f64>) {
    let w = ((0.1 * fs).round() as usize).max(1);
    let mut t = Vec::new();
    let mut v = Vec::new();
    let mut i = 0;
    while i + w < angle.len() {
        t.push(start_s + (i as f64 + 0.5 * w as f64) / fs);
        v.push((angle[i + w] - angle[i]) / TAU * fs / w as f64);
        i += w;
    }
    (t, v)
}

/// `speed` of analyze's JSON (docs/reference.md §4): the profile, and with
/// `--tacholess` how the angle was estimated and how good it is.
fn speed_json(
    mean_hz: f64,
    min_hz: f64,
    max_hz: f64,
    tacholess: Option<&(TacholessSettings, TacholessEstimate)>,
) -> serde_json::Value {
    let mut v = json!({"mean_hz": mean_hz, "min_hz": min_hz, "max_hz": max_hz});
    if let Some((s, e)) = tacholess {
        v["tacholess"] = json!({
            "speed_hint_hz": s.speed_hint_hz,
            "ref_order": s.ref_order,
            "tolerance": s.tolerance,
            "mean_hz": e.mean_speed_hz,
            "mean_sd_hz": e.mean_speed_sd_hz,
            "angle_sd_rad": e.angle_sd_rad,
            "ridge_snr_db": e.ridge_snr_db,
            "line_snr_db": e.line_snr_db,
            "warnings": e.warnings,
            "track": e.track,
        });
    }
    v
}

/// Runs the pipeline over the record's batches; calibrations run as soon as a block asks.
pub(crate) fn run_pipeline(
    pipeline: &mut MachinePipeline,
    feed: Feed,
    channel: &str,
    run_jobs: bool,
    who: &str,
) -> Result<Vec<BlockRecord>, CliError> {
    let mut progress = Progress::new(who);
    let blocks = cyclomon::pipeline::offline::run_recording_with_progress(
        pipeline,
        feed.recording,
        feed.tacho_ppr,
        feed.torque_stream,
        channel,
        run_jobs,
        &mut |n| eprintln!("cyclomon {who}: note: {n}"),
        &mut |f| progress.update(f),
    );
    progress.finish();
    Ok(blocks?)
}

/// [`run_pipeline`] with every calibration run, the first block's baseline by `ahead`
/// (computed by the caller on another thread, [`offline::AheadJob::split`]).
fn run_pipeline_ahead(
    pipeline: &mut MachinePipeline,
    feed: &Feed,
    channel: &str,
    ahead: Option<offline::Ahead>,
    who: &str,
) -> Result<Vec<BlockRecord>, CliError> {
    let mut progress = Progress::new(who);
    let blocks = offline::run_recording_ahead(
        pipeline,
        &feed.recording,
        feed.tacho_ppr,
        feed.torque_stream,
        channel,
        ahead,
        &mut |n| eprintln!("cyclomon {who}: note: {n}"),
        &mut |f| progress.update(f),
    );
    progress.finish();
    Ok(blocks?)
}

/// The record's summary judged against one calibration.
struct Judged {
    calibration: Calibration,
    /// Per indicator (in order): its limits and level, `None` without limits.
    limits: Vec<Option<(Thresholds, Level)>>,
    /// Per indicator (in order): the model baseline and the record's noise floor.
    baselines: Vec<(f64, f64)>,
    /// The worst component level (`not_ok` when no family indicator has limits).
    level: Level,
    /// One per suspected component, worst first ([`diagnose_components`]).
    findings: Vec<Finding>,
}

fn judge_summary(
    calibration: Calibration,
    orders: &[CharacteristicOrder],
    plan: &FamilyPlan,
    alert_factor: f64,
    indicators: &[IndicatorValue],
    noise_floor: &[f64],
) -> Judged {
    let baselines: Vec<(f64, f64)> = indicators
        .iter()
        .zip(noise_floor)
        .map(|(i, &floor)| (calibration.baseline(&i.name).unwrap_or(f64::NAN), floor))
        .collect();
    let limits: Vec<Option<(Thresholds, Level)>> = indicators
        .iter()
        .zip(noise_floor)
        .map(|(i, &floor)| {
            calibration
                .limits_with_floor(&i.name, floor)
                .map(|t| (t, t.level_of(i.amplitude_rms)))
        })
        .collect();
    // The component diagnosis of the daemon's alarms, on the record's average.
    let readings: Vec<FamilyReading<'_>> = orders
        .iter()
        .zip(indicators)
        .zip(&limits)
        .filter(|((o, _), _)| !matches!(o.kind, IndicatorKind::Line))
        .filter_map(|((o, i), l)| {
            l.map(|(t, level)| FamilyReading {
                indicator: &o.name,
                component: o.suspect,
                level,
                value: i.amplitude_rms,
                alert: t.alert,
                danger: t.danger,
                // The level the limits stand on: a file's healthy median where its
                // limits come from data, else the alert over its factor.
                healthy: match calibration.limit_source(&o.name) {
                    LimitSource::Data => calibration.baseline(&o.name).unwrap_or(f64::NAN),
                    LimitSource::Model => t.alert / alert_factor,
                },
            })
        })
        .collect();
    let findings = diagnose_components(plan, &readings);
    let level = if readings.is_empty() {
        Level::NotOk
    } else {
        findings.first().map_or(Level::Ok, |f| f.level)
    };
    Judged {
        level,
        findings,
        calibration,
        limits,
        baselines,
    }
}

/// `diagnosis` of docs/reference.md §4: the level, the suspects (all findings' in
/// rank order), per suspect its score and evidence, per finding why several suspects
/// remain, and `location`: per suspect whose family `--localise` found significant,
/// the located part's index (e.g. `{"housing_pin": 7}`); null when there is none.
fn diagnosis_json(
    level: Level,
    findings: &[Finding],
    localisation: Option<&LocalisationReport>,
) -> serde_json::Value {
    let num = |x: f64| if x.is_finite() { json!(x) } else { json!(null) };
    let suspects: Vec<&str> = findings
        .iter()
        .flat_map(|f| f.suspects.iter().map(|s| s.component))
        .collect();
    let mut score = serde_json::Map::new();
    let mut evidence = serde_json::Map::new();
    for s in findings.iter().flat_map(|f| &f.suspects) {
        score.insert(s.component.to_owned(), num(s.score));
        evidence.insert(
            s.component.to_owned(),
            s.evidence
                .iter()
                .map(|e| {
                    json!({
                        "indicator": e.indicator,
                        "level": e.level,
                        "value": num(e.value),
                        "alert": num(e.alert),
                        "danger": num(e.danger),
                        "over_alert_db": num(e.over_alert_db),
                    })
                })
                .collect(),
        );
    }
    let alarms: Vec<serde_json::Value> = findings
        .iter()
        .map(|f| {
            json!({
                "component": f.component,
                "level": f.level,
                "suspects": f.suspects.iter().map(|s| s.component).collect::<Vec<_>>(),
                "reason": f.reason,
            })
        })
        .collect();
    let located = localisation
        .iter()
        .flat_map(|l| &l.families)
        .filter_map(|r| {
            r.location
                .as_ref()
                .map(|l| (r.family.as_str(), l.index, l.significant))
        });
    let location = location_json(&suspects, located);
    json!({
        "level": level,
        "suspects": suspects,
        "score": score,
        "evidence": evidence,
        "findings": alarms,
        "location": location,
    })
}

/// `diagnosis.location`: per suspect, the index of its family's located part where that
/// localisation is significant (`(family, index, significant)`); null when none is.
fn location_json<'a>(
    suspects: &[&str],
    located: impl Iterator<Item = (&'a str, u32, bool)>,
) -> serde_json::Value {
    let mut location = serde_json::Map::new();
    for (family, index, significant) in located {
        if significant && suspects.contains(&family) {
            location.insert(family.to_owned(), json!(index));
        }
    }
    if location.is_empty() {
        json!(null)
    } else {
        json!(location)
    }
}

/// `blocks[]` of docs/reference.md §4: the same JSON as `watch --indicators --json`
/// prints for the daemon's indicator sets, times from the record's first sample.
fn blocks_json(blocks: &[BlockRecord]) -> serde_json::Value {
    blocks
        .iter()
        .map(|b| {
            let mut v = json!(BlockJson::of(&indicator_set("", b), false));
            if let Some(e) = &b.efficiency {
                v["efficiency"] = efficiency_json(e);
            }
            v["standstill_s"] = json!(b.standstill_s);
            v["reversals"] = json!(b.reversals);
            v
        })
        .collect()
}

/// A block's `efficiency` (docs/reference.md §4): NaN values as null.
fn efficiency_json(e: &EfficiencyEstimate) -> serde_json::Value {
    let num = |x: f64| if x.is_finite() { json!(x) } else { json!(null) };
    json!({
        "measured": num(e.measured),
        "model": num(e.model),
        "drop_points": num(e.drop_points),
        "input_torque_nm": num(e.input_torque_nm),
        "output_torque_nm": num(e.output_torque_nm),
        "skipped": e.skipped.map(|s| s.as_str()),
    })
}

/// The record's efficiency over its judged blocks: (mean measured η, model η, judged
/// blocks, skipped blocks); `None` without efficiency monitoring.
fn efficiency_summary(blocks: &[BlockRecord]) -> Option<(f64, f64, usize, usize)> {
    let all: Vec<&EfficiencyEstimate> = blocks
        .iter()
        .filter_map(|b| b.efficiency.as_ref())
        .collect();
    let model = all.first()?.model;
    let judged: Vec<f64> = all
        .iter()
        .map(|e| e.measured)
        .filter(|m| m.is_finite())
        .collect();
    let mean = if judged.is_empty() {
        f64::NAN
    } else {
        judged.iter().sum::<f64>() / judged.len() as f64
    };
    Some((mean, model, judged.len(), all.len() - judged.len()))
}

pub fn run(args: Args) -> Result<(), CliError> {
    // The flags' ranges are checked as they are parsed (`flags`); K and R from the
    // configuration are within them (`analysis.samples_per_rev`, `revs_per_block`).
    let settings = config::load(args.config.as_deref())?;
    let template = machine_of(&settings, &args)?;
    let drive = match &args.drive {
        Some(p) => cyclomon::io::read_drive(p)?,
        None => template.drive.clone(),
    };
    let pin_fault_discs = args
        .pin_fault_discs
        .unwrap_or(template.pin_fault_discs as u32);
    if !(1..=drive.discs).contains(&pin_fault_discs) {
        return Err(CliError::usage(format!(
            "--pin-fault-discs {pin_fault_discs}: allowed 1 to {} (the drive's discs)",
            drive.discs
        )));
    }
    let pin_offset_deg = match args.pin_offset_deg {
        Some(d) => {
            check_pin_offset(d).map_err(|e| CliError::usage(format!("--pin-offset-deg {e}")))?
        }
        None => template.pin_offset_deg,
    };
    let mut analysis = settings.analysis.clone();
    // A calibration file: its drive must be this one, its analysis settings apply.
    let cal_file = match &args.calibration {
        Some(p) => {
            let f = CalibrationFile::read(p)?;
            f.check_drive(&p.display().to_string(), &drive)?;
            // With --machine the file must be that machine's (its statistics are).
            if let Some(id) = &args.machine {
                f.check_machine(&p.display().to_string(), id)?;
            }
            let a = &f.analysis;
            analysis.samples_per_rev = a.samples_per_rev;
            analysis.revs_per_block = a.revs_per_block;
            analysis.overlap = a.overlap;
            analysis.band_bins = a.band_bins;
            analysis.average_alpha = a.average_alpha;
            analysis.window = a.window.parse().map_err(|_| {
                CliError::usage(format!(
                    "{}: analysis.window = \"{}\" is not a window",
                    p.display(),
                    a.window
                ))
            })?;
            Some((p.display().to_string(), std::sync::Arc::new(f)))
        }
        None => None,
    };
    let k = args.samples_per_rev.unwrap_or(analysis.samples_per_rev);
    let r = args.revs_per_block.unwrap_or(analysis.revs_per_block);
    let window = args.window.unwrap_or(analysis.window);
    analysis.samples_per_rev = k;
    analysis.window = window;
    analysis.overlap = args.overlap.unwrap_or(analysis.overlap);
    analysis.band_bins = args.band_bins.unwrap_or(analysis.band_bins);
    analysis.average_alpha = args.exp_average.unwrap_or(analysis.average_alpha);
    let mut thresholds = settings.thresholds.clone();
    let ratio = |db: f64| 10f64.powf(db / 20.0);
    if let Some(db) = args.alert_db {
        thresholds.alert_factor = ratio(db);
    }
    if let Some(db) = args.danger_db {
        thresholds.danger_factor = ratio(db);
    }

    let mut rec = read_recording_with(
        &args.input,
        args.fs,
        args.channels.as_deref(),
        &args.layout.layout(),
    )?;
    let fs = rec.sample_rate_hz;
    let input = args.input.display();
    let channel_index = match &args.channel {
        None => 0,
        Some(name) => rec
            .accel
            .iter()
            .position(|c| &c.name == name)
            .ok_or_else(|| {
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
    // The torque column is the machine's torque stream, unless a torque is given or the
    // configured machine takes a fixed one.
    let torque_stream = args.torque.is_none()
        && rec.torque_nm.is_some()
        && (args.config.is_none() || matches!(template.torque, TorqueSource::Stream { .. }));
    // The record's size as read (the feed may take its columns: `rec` keeps the rest).
    let (rec_samples, rec_duration_s) = (rec.len(), rec.duration_s());
    let (mut feed, taken) = prepare_taking(
        &args.input,
        args.tacho_ppr,
        args.counts_per_rev,
        args.layout.layout().angle_counts_per_rev().is_some(),
        &mut rec,
        channel_index,
        torque_stream,
        args.tacholess.settings(f64::from(drive.pins)),
    )?;
    let accel = &rec.accel[channel_index];
    // The whole vibration column, wherever it is now.
    let accel_values: &[f64] = if taken {
        &feed.recording.accel[0].values
    } else {
        &accel.values
    };
    let samples = feed.samples;
    let feed_torque = feed.torque_stream;
    let (mean_hz, chunk_min, chunk_max) = feed.speed;
    if !(mean_hz.is_finite() && mean_hz * samples as f64 / fs >= 1.0) {
        return Err(CliError::data(format!(
            "{input}: the shaft angle never advances (less than one revolution in {:.3} s)",
            samples as f64 / fs
        )));
    }
    let revs_total = mean_hz * samples as f64 / fs;
    // The default R resolves the fault orders; a record too short for one such block
    // (the paper's 20 s Table 2 record at 4 Hz holds 80 revolutions, R = 87) is still
    // analysed, in one block as long as it allows, with a note. An explicit R is kept.
    analysis.revs_per_block = match args.revs_per_block {
        None if cal_file.is_none()
            && revs_total < (r + 1) as f64
            && revs_total >= (MIN_FALLBACK_REVS + 1) as f64 =>
        {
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
    let r = analysis.revs_per_block;

    // The machine as the daemon would run it. With --config its speed window is the
    // configured one (anti-aliasing holds down to its minimum); without, the record's own
    // slowest stretch (at least an eighth of its mean speed) sets the minimum.
    let torque_column = rec
        .torque_nm
        .as_deref()
        .or(feed.recording.torque_nm.as_deref());
    let torque = match (args.torque, torque_column) {
        (Some(t), _) => Some(t),
        (None, Some(col)) if feed_torque && !col.is_empty() => {
            Some(col.iter().sum::<f64>() / col.len() as f64)
        }
        _ => None,
    };
    let mut machine = template.clone();
    machine.drive = drive;
    machine.pin_fault_discs = pin_fault_discs as usize;
    if let Some(f) = args.resonance_hz {
        machine.resonance_hz = Some(f);
    }
    machine.accel_channels = vec![if accel.name.is_empty() {
        "accel".to_string()
    } else {
        accel.name.clone()
    }];
    machine.angle_source = match feed.tacho_ppr {
        Some(pulses_per_rev) => AngleSource::Tacho { pulses_per_rev },
        None => AngleSource::Encoder,
    };
    machine.torque = match (args.torque, feed.torque_stream) {
        (Some(nm), _) => TorqueSource::Fixed { nm },
        (None, true) => TorqueSource::Stream {
            initial_nm: torque.unwrap_or(f64::NAN),
        },
        // A configured machine keeps its own torque; the embedded default's example
        // torque is not the record's.
        (None, false) if args.config.is_some() => template.torque,
        (None, false) => TorqueSource::Fixed { nm: f64::NAN },
    };
    let torque = match machine.torque {
        TorqueSource::Fixed { nm } if nm.is_finite() => Some(nm),
        _ => torque,
    };
    // Efficiency: the flag's load with the configured (or default) limits.
    if let Some(load) = args.output_torque {
        machine.efficiency = Some(EfficiencySettings {
            output_torque_nm: load,
            ..template
                .efficiency
                .unwrap_or_else(|| EfficiencySettings::new(load))
        });
    }
    if machine.efficiency.is_some() && !feed.torque_stream {
        return Err(CliError::usage(format!(
            "--output-torque{}: the efficiency needs the input torque measured: a torque_nm \
             column in {input} (and no --torque)",
            if args.output_torque.is_none() {
                " (from the configured machine's efficiency table)"
            } else {
                ""
            }
        )));
    }
    if args.config.is_none() {
        machine.speed_min_hz = chunk_min.max(mean_hz / 8.0);
        machine.speed_max_hz = machine.speed_max_hz.max(2.0 * chunk_max);
    }
    let mut ps = PipelineSettings::new(&analysis, &thresholds, &settings.alarms, &machine)
        .map_err(|e| {
            CliError::usage(format!("--alert-db/--danger-db or the configuration: {e}"))
        })?;
    ps.keep_spectra = false;
    ps.keep_block_spectra = true;
    if let Some((path, f)) = &cal_file {
        f.check_analysis(path, &cyclomon::pipeline::calibrate::analysis_info(&ps))?;
        if !f.speed_only() && torque.is_none() {
            return Err(CliError::data(format!(
                "{input}: no torque, but the calibration {path} spans speed × torque: give \
                 --torque NM or record a torque_nm column"
            )));
        }
        ps.cache.bins = f.bins;
        ps.cache.scale = ScaleMode::File {
            path: path.clone(),
            scale: f.model.scale,
        };
        ps.cache.file = Some(std::sync::Arc::clone(f));
    }
    // The indicators judged: the order lines and the family combs.
    let orders = ps.orders.clone();
    let mut pipeline = MachinePipeline::new(ps.clone())
        .map_err(|e| CliError::usage(format!("the analysis settings: {e}")))?;
    // Said once the record gave blocks: bad input stays one message (reference.md §2).
    let unresolved = ps.unresolved(Some(fs));
    let channel = machine.accel_channels[0].clone();
    let source = feed.source;
    // A healthy reference is read first: both go through the same resampler (the same
    // lowest speed), so that their synchronous parts cancel.
    let localise = args.localise
        || args.tsa_reference.is_some()
        || args.tsa_png.is_some()
        || args.pin_offset_deg.is_some();
    let reference = match &args.tsa_reference {
        Some(p) => Some(read_reference(p, &args, &accel.name, machine.drive.pins)?),
        None => None,
    };
    let loc_settings = LocalisationSettings {
        samples_per_rev: k,
        min_speed_hz: reference.as_ref().map_or(machine.speed_min_hz, |r| {
            r.min_speed_hz.min(machine.speed_min_hz)
        }),
        pin_offset_deg,
        pin_discs: pin_fault_discs,
        roller_discs: OrderOptions::default().roller_fault_discs,
        kinematics: OrderOptions::default().kinematics,
        roller_defect: OrderOptions::default().roller_defect,
        false_alarm: args.tsa_false_alarm,
    };
    // The angle fed starts at the recording's sample `feed.first` (a tacho's first pulse).
    let record_avg = if localise {
        Some(record_averages(
            &machine.drive,
            &accel_values[feed.first..],
            feed.angle(),
            fs,
            &loc_settings,
        )?)
    } else {
        None
    };
    let tacholess = feed.tacholess.take();
    let feed_start_s = feed.recording.start_s;
    let speed_series = args
        .speed_png
        .as_ref()
        .map(|_| speed_against_time(feed.angle(), fs, feed.recording.start_s));
    // Order tracks and the frequency × speed map read the vibration against the angle fed.
    let track = match &args.track {
        Some(list) => {
            let o = track_orders(list, &orders)?;
            let revs = args.track_revs.unwrap_or(TRACK_REVS);
            for (a, b) in unresolved_pairs(&o, revs) {
                eprintln!(
                    "cyclomon analyze: warning: --track: orders {a} and {b} are closer than \
                     the frames resolve ({:.3} orders with --track-revs {revs}); each track \
                     holds some of the other (raise --track-revs)",
                    2.0 / revs
                );
            }
            Some((o, revs))
        }
        None => None,
    };
    // The side thread reads the angle while the pipeline reads the recording (both
    // borrow it), for the outputs that need it.
    let angle: &[f64] = if track.is_some() || args.rpm_map.is_some() {
        feed.angle()
    } else {
        &[]
    };
    let first = feed.first;
    let aligned = &accel_values[first..(first + angle.len()).min(accel_values.len())];
    let angle = &angle[..aligned.len()];
    // The Welch spectrum of the whole record, the tracks and the map need none of the
    // pipeline's results: they run on a second core while the pipeline runs on this one,
    // after the model baseline of the first block's likely bin, which the pipeline waits
    // for when its first block is complete (so it must not share that core with them).
    let (ahead, ahead_work) =
        offline::AheadJob::guess(&pipeline, &feed.recording, feed.torque_stream)
            .map(offline::AheadJob::split)
            .unzip();
    let (blocks, side) = std::thread::scope(|s| {
        let side = s.spawn(|| {
            if let Some(work) = ahead_work {
                work();
            }
            let fspec = frequency_spectrum(accel_values, fs, 1 << 18, window);
            let tracks = track
                .as_ref()
                .map(|(o, revs)| order_tracks(aligned, angle, fs, feed_start_s, o, *revs));
            let rpm = args
                .rpm_map
                .as_ref()
                .map(|_| rpm_freq_map(aligned, angle, fs, rpm_segment(aligned.len()), 40));
            (fspec, tracks, rpm)
        });
        let blocks = run_pipeline_ahead(&mut pipeline, &feed, &channel, ahead, "analyze");
        let side = side
            .join()
            .map_err(|_| CliError::runtime("the frequency spectrum's thread failed"));
        (blocks, side)
    });
    let (blocks, (fspec, tracks, rpm)) = (blocks?, side?);
    let tracks = tracks
        .transpose()
        .map_err(|e| CliError::data(format!("{input}: --track: {e}")))?;
    let rpm = rpm
        .transpose()
        .map_err(|e| CliError::data(format!("{input}: --rpm-map: {e}")))?;
    if blocks.is_empty() {
        return Err(CliError::data(format!(
            "{input}: fewer samples than one block: the record holds {revs_total:.1} revolutions \
             of the shaft, a block needs {r} whole revolutions in one direction \
             (lower --revs-per-block)"
        )));
    }
    for w in &unresolved {
        eprintln!("cyclomon analyze: warning: {w}");
    }

    // The record as a whole: the linear average of every block's own spectrum.
    let resolution = 1.0 / r as f64;
    let mut averager =
        SpectrumAverager::new(Averaging::Linear).map_err(|e| CliError::runtime(e.to_string()))?;
    let mut map = OrderMap::new(resolution);
    // The envelope spectra of the blocks whose resonance band fitted.
    let mut env_averager =
        SpectrumAverager::new(Averaging::Linear).map_err(|e| CliError::runtime(e.to_string()))?;
    for b in &blocks {
        let Some((_, spectrum)) = b.block_spectra.first() else {
            continue;
        };
        averager.add(spectrum);
        if let Some((_, e)) = b.block_envelopes.first()
            && !e.is_empty()
        {
            env_averager.add(e);
        }
        if args.map.is_some() {
            let s = |ns: i64| (ns - b.origin_ns) as f64 * 1e-9;
            map.rows.push(OrderMapRow {
                start_time_s: s(b.block_start_ns),
                end_time_s: s(b.block_end_ns),
                speed: SpeedStats {
                    mean_hz: b.speed_hz.abs(),
                    min_hz: b.speed_min_hz,
                    max_hz: b.speed_max_hz,
                    standstill_s: b.standstill_s,
                    reversals: b.reversals,
                },
                direction: if b.speed_hz < 0.0 { -1 } else { 1 },
                amplitude_rms: spectrum.clone(),
            });
        }
    }
    let smin = blocks
        .iter()
        .map(|b| b.speed_min_hz)
        .fold(f64::INFINITY, f64::min);
    let smax = blocks.iter().map(|b| b.speed_max_hz).fold(0.0, f64::max);
    let amp = averager.amplitude_rms();
    let enbw = Window::new(window, k * r).enbw_bins();
    let bank = IndicatorBank::new(orders.clone(), analysis.band_bins, resolution, enbw);
    let env = env_averager.amplitude_rms();
    let mut indicators = Vec::new();
    bank.compute_with_envelope(&amp, &env, &mut indicators);
    // The record's own noise at each order, over ± half an order (at least 8 bins).
    let floor_half_width = cyclomon::dsp::analysis::floor_half_width_bins(resolution);
    let noise_floor = bank.noise_floor_with_envelope(&amp, &env, floor_half_width);
    let mut judged = match (&cal_file, torque) {
        (Some((path, f)), t) => {
            let point = OperatingPoint::new(mean_hz, t.unwrap_or(0.0));
            let bin = f.bin_of(&point).ok_or_else(|| {
                CliError::data(format!(
                    "operating point {mean_hz} Hz, {} N·m is outside every bin",
                    point.torque_nm
                ))
            })?;
            let calibration = f
                .calibration(&bin, path)
                .map_err(|e| CliError::data(format!("{input}: {e}")))?;
            Some(judge_summary(
                calibration,
                &orders,
                &ps.families,
                ps.cache.factors.alert(),
                &indicators,
                &noise_floor,
            ))
        }
        (None, Some(t)) => {
            let point = OperatingPoint::new(mean_hz, t);
            let bin = ps.cache.bins.bin_of(&point).ok_or_else(|| {
                CliError::data(format!(
                    "operating point {mean_hz} Hz, {t} N·m is outside every bin"
                ))
            })?;
            let calibration = match pipeline.monitor().cache().get(&bin) {
                Some(c) => c.clone(),
                None => ps
                    .calibrate_at(fs, &point)
                    .map_err(|e| CliError::data(format!("torque {t} N·m: {e}")))?
                    .ok_or_else(|| CliError::runtime("no calibration for the record's bin"))?,
            };
            Some(judge_summary(
                calibration,
                &orders,
                &ps.families,
                ps.cache.factors.alert(),
                &indicators,
                &noise_floor,
            ))
        }
        (None, None) => None,
    };
    let peaks = largest_peaks(&amp, resolution, 0.5 * resolution, args.peaks);
    let fpeaks = fspec.as_ref().map_or_else(Vec::new, |f| {
        largest_peaks(
            &f.amplitude_rms,
            f.resolution_hz,
            0.5 * f.resolution_hz,
            args.peaks,
        )
    });
    let max_order = (amp.len() - 1) as f64 * resolution;
    let reference_averages = match (&reference, &args.tsa_reference) {
        (Some(r), Some(p)) => Some(
            record_averages(&machine.drive, &r.accel, &r.angle, r.fs, &loc_settings)
                .map_err(|e| CliError::data(format!("--tsa-reference {}: {e}", p.display())))?,
        ),
        _ => None,
    };
    let localisation = record_avg.as_ref().map(|avg| {
        localise_record(
            &machine.drive,
            avg,
            reference_averages.as_ref(),
            &loc_settings,
            mean_hz,
        )
    });
    for (_, why) in localisation.iter().flat_map(|l| &l.skipped) {
        eprintln!("cyclomon analyze: warning: localisation: {why}");
    }
    // Rule 6 of docs/alarms.md: where the spectra leave the part ambiguous, the
    // synchronous average decides, as in the daemon.
    if let (Some(j), Some(l)) = (judged.as_mut(), localisation.as_ref()) {
        let findings = std::mem::take(&mut j.findings);
        j.findings = confirm_by_synchronous_average(&ps.families, findings, &mut |c| match l
            .families
            .iter()
            .find(|f| f.family.as_str() == c)
        {
            Some(FamilyResult {
                location: Some(loc),
                ..
            }) if loc.significant => Synchronous::Located(located_account(
                c,
                loc.index,
                &loc.candidates,
                loc.statistic,
                loc.limit,
                loc_settings.false_alarm,
            )),
            Some(_) => Synchronous::NotSignificant,
            None => Synchronous::Untested,
        });
    }

    let mut text = String::new();
    if args.json {
        let mut out = json!({
            "input": {
                "file": args.input.display().to_string(),
                "samples": rec_samples,
                "sample_rate_hz": fs,
                "duration_s": rec_duration_s,
                "angle_source": source,
                "channel": accel.column_name(),
            },
            "speed": speed_json(mean_hz, chunk_min, chunk_max, tacholess.as_ref()),
            "order_spectrum": {
                "resolution": resolution,
                "samples_per_rev": k,
                "revs_per_block": r,
                "blocks": blocks.len(),
                "window": window.as_str(),
                "overlap": analysis.overlap,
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
            "blocks": blocks_json(&blocks),
        });
        if let Some(l) = &localisation {
            out["localisation"] = localisation_json(l);
        }
        if let Some(t) = &tracks {
            out["tracks"] = tracks_json(t);
        }
        if let Some((mean, model, judged, skipped)) = efficiency_summary(&blocks) {
            let num = |x: f64| if x.is_finite() { json!(x) } else { json!(null) };
            out["efficiency"] = json!({
                "measured": num(mean),
                "model": model,
                "drop_points": num(100.0 * (model - mean)),
                "blocks_judged": judged,
                "blocks_skipped": skipped,
            });
        }
        if let Some(j) = &judged {
            out["diagnosis"] = diagnosis_json(j.level, &j.findings, localisation.as_ref());
            out["calibration"] = json!({
                "id": j.calibration.id,
                "scale": j.calibration.scale.as_str(),
                "speed_hz": j.calibration.centre.speed_hz,
                "torque_nm": j.calibration.centre.torque_nm,
                "bin": cal_file.as_ref().map_or_else(
                    || ps.cache.bins.label(&j.calibration.bin),
                    |(_, f)| f.label(&j.calibration.bin),
                ),
                "file": cal_file.as_ref().map(|(p, _)| p.clone()),
                "file_id": cal_file.as_ref().map(|(_, f)| f.id.clone()),
                "speed_only": cal_file.as_ref().is_some_and(|(_, f)| f.speed_only()),
            });
        }
        text.push_str(&format!("{out}\n"));
    } else {
        let _ = writeln!(
            text,
            "{input}: {} samples at {fs} Hz ({:.3} s), angle from the {}",
            rec_samples,
            rec_duration_s,
            if source == "tacholess" {
                "vibration (tacholess)"
            } else {
                source
            }
        );
        if let Some((s, e)) = &tacholess {
            let _ = writeln!(
                text,
                "tacholess: the line at order {} tracked near {} Hz (ridge {:.1} dB over the \
                 band, line SNR {:.1} dB): mean speed {:.5} ± {:.5} Hz, angle ± {:.2e} rad",
                s.ref_order,
                s.speed_hint_hz,
                e.ridge_snr_db,
                e.line_snr_db,
                e.mean_speed_hz,
                e.mean_speed_sd_hz,
                e.angle_sd_rad
            );
        }
        let _ = writeln!(
            text,
            "speed: mean {mean_hz:.4} Hz, blocks from {smin:.4} to {smax:.4} Hz; \
             {} blocks of {r} revolutions at {k} samples/rev (resolution {resolution:.5} orders, up to order {max_order:.1}), {window} window",
            blocks.len(),
        );
        let spanning = blocks.iter().filter(|b| b.reversals > 0).count();
        let still = blocks.iter().filter(|b| b.standstill_s > 0.0).count();
        if spanning > 0 || still > 0 {
            let most = blocks.iter().map(|b| b.standstill_s).fold(0.0, f64::max);
            let _ = writeln!(
                text,
                "motion: {spanning} blocks span a reversal (blocks run over the distance the shaft \
                 travels); {still} blocks held a standstill, skipped and not in their speed \
                 (up to {most:.3} s in one)",
            );
        }
        let _ = writeln!(text, "largest order peaks:");
        for p in &peaks {
            let _ = writeln!(
                text,
                "  order {:>10.4}  {:>12.5e} RMS",
                p.position, p.amplitude_rms
            );
        }
        let _ = writeln!(
            text,
            "indicators of the averaged spectrum (band RMS, ±{} bins):",
            analysis.band_bins
        );
        // Columns as wide as the longest name (`env_output_roller` is 17 characters).
        let widest = |len: fn(&IndicatorValue) -> usize| {
            indicators.iter().map(len).max().unwrap_or(0).max(14)
        };
        let (name_w, family_w) = (widest(|i| i.name.len()), widest(|i| i.family.len()));
        for (n, i) in indicators.iter().enumerate() {
            let _ = write!(
                text,
                "  {:<name_w$} {:<family_w$} order {:>9.4}  {:>12.5e} RMS",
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
                let _ = writeln!(text, "diagnosis: {}", j.level);
                for f in &j.findings {
                    let names: Vec<String> = f
                        .suspects
                        .iter()
                        .map(|s| format!("{} ({:+.1} dB)", s.component, s.score))
                        .collect();
                    let _ = writeln!(text, "  {}: {}", f.level, names.join(", "));
                    for s in &f.suspects {
                        for e in &s.evidence {
                            let _ = writeln!(
                                text,
                                "    {} {:.4e} over alert {:.4e} by {:+.1} dB ({})",
                                e.indicator, e.value, e.alert, e.over_alert_db, e.level
                            );
                        }
                    }
                    if !f.reason.is_empty() {
                        let _ = writeln!(text, "    why: {}", f.reason);
                    }
                }
                match &cal_file {
                    Some((path, f)) => {
                        let data = j
                            .calibration
                            .limit_sources
                            .iter()
                            .filter(|(_, s)| *s == LimitSource::Data)
                            .count();
                        let _ = writeln!(
                            text,
                            "calibration {} from {path} (bin {}{}): {data} of {} indicators' limits from healthy data, the rest from the identified model",
                            j.calibration.id,
                            f.label(&j.calibration.bin),
                            if f.speed_only() { ", speed alone" } else { "" },
                            j.calibration.limit_sources.len()
                        );
                    }
                    None => {
                        let _ = writeln!(
                            text,
                            "calibration {}: healthy model at {} Hz, {} N·m{}, amplitudes taken in model units",
                            j.calibration.id,
                            j.calibration.centre.speed_hz,
                            j.calibration.centre.torque_nm,
                            match (j.calibration.bin.swing_percent, j.calibration.model_traced) {
                                (0, _) => String::new(),
                                (w, true) => format!(
                                    ", swing class {w} %, the model along the speed trace of the block that opened the bin"
                                ),
                                (w, false) => format!(", swing class {w} %"),
                            }
                        );
                    }
                }
                // The summary is judged in the record's mean operating point; blocks in
                // other bins (another speed, torque or swing class) have their own.
                let summary_bin = cal_file.as_ref().map_or_else(
                    || ps.cache.bins.label(&j.calibration.bin),
                    |(_, f)| f.label(&j.calibration.bin),
                );
                let mut elsewhere: Vec<&str> = blocks
                    .iter()
                    .map(|b| b.operating_point.as_str())
                    .filter(|p| *p != summary_bin)
                    .collect();
                let moved = elsewhere.len();
                elsewhere.sort_unstable();
                elsewhere.dedup();
                if moved > 0 {
                    let _ = writeln!(
                        text,
                        "  the summary is judged in bin {summary_bin}; {moved} of {} blocks fall in other bins ({}) and are judged in their own",
                        blocks.len(),
                        elsewhere.join(", ")
                    );
                }
                let worst = blocks
                    .iter()
                    .flat_map(|b| b.indicators.iter().map(|i| i.level))
                    .filter(|l| l.is_condition())
                    .max()
                    .unwrap_or(Level::Ok);
                let _ = writeln!(
                    text,
                    "per block, as the daemon judges it: worst level {worst} over {} blocks (--json: blocks)",
                    blocks.len()
                );
            }
            None => {
                let _ = writeln!(
                    text,
                    "note: no torque (give --torque NM or a torque_nm column): no thresholds or levels"
                );
            }
        }
        if let Some((mean, model, judged, skipped)) = efficiency_summary(&blocks) {
            let _ = writeln!(
                text,
                "efficiency: measured {mean:.4} (mean of {judged} steady blocks, {skipped} not \
                 judged), model {model:.4}: drop {:.2} points",
                100.0 * (model - mean)
            );
            for b in &blocks {
                let Some(e) = &b.efficiency else { continue };
                let t = (b.block_start_ns - b.origin_ns) as f64 * 1e-9;
                let level = b
                    .indicators
                    .iter()
                    .find(|i| i.name == cyclomon::monitor::efficiency::INDICATOR)
                    .map_or(Level::NotOk, |i| i.level);
                match e.skipped {
                    None => {
                        let _ = writeln!(
                            text,
                            "  block at {t:>9.3} s  η {:.4}  drop {:>6.2} points  input {:.4} N·m  {level}",
                            e.measured, e.drop_points, e.input_torque_nm
                        );
                    }
                    Some(s) => {
                        let _ = writeln!(text, "  block at {t:>9.3} s  not judged: {}", s.as_str());
                    }
                }
            }
        }
        if let Some(l) = &localisation {
            localisation_text(&mut text, l);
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

    // One marker per distinct order (coinciding orders share it: `rotation_1/housing_pin`);
    // the charts stack labels in rows so that none overlaps another.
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
        m.sort_by(|a, b| a.x.total_cmp(&b.x));
        m
    };
    let unit = accel_unit(&args.input);
    let db = args.db;
    let y_label = if db {
        format!("amplitude [dB re 1 {unit} RMS]")
    } else {
        format!("amplitude [{unit} RMS]")
    };
    let order_range = args.orders.map(|(lo, hi)| (lo, hi.min(max_order)));
    if let Some((lo, hi)) = order_range.filter(|(lo, hi)| lo >= hi) {
        return Err(CliError::usage(format!(
            "--orders {lo}:{hi}: the spectrum ends at order {max_order:.2}"
        )));
    }
    let spectrum_chart = |title: String, x_label: &str, amp: &[f64], res: f64| {
        let (x, y) = for_plot(amp, res, 2400, 1e-6);
        let mut chart = Chart::new(title, x_label, y_label.as_str()).series(
            "",
            x,
            to_axis(y, db),
            SeriesStyle::Stems,
        );
        chart.y_log = !db;
        chart.y_db = db;
        chart
    };
    if let Some(path) = &args.plot {
        // Only the range shown is thinned for the plot (a narrow range keeps every bin).
        let (lo_bin, hi_bin) = order_range.map_or((0, amp.len()), |(lo, hi)| {
            (
                ((lo / resolution).floor() as usize).min(amp.len()),
                ((hi / resolution).ceil() as usize + 1).min(amp.len()),
            )
        });
        let mut chart = spectrum_chart(
            format!(
                "Order spectrum ({} blocks of {r} rev, {} window, mean speed {mean_hz:.2} Hz)",
                blocks.len(),
                window
            ),
            "order [cycles per input revolution]",
            &amp[lo_bin..hi_bin],
            resolution,
        );
        for s in &mut chart.series {
            s.x.iter_mut()
                .for_each(|x| *x += lo_bin as f64 * resolution);
        }
        chart.x_range = order_range;
        chart.markers = markers.clone();
        write_chart(path, &chart)?;
    }
    if let Some(path) = &args.map {
        write_order_map(
            path,
            &map,
            order_range.unwrap_or((0.0, max_order)),
            &markers,
            &format!(
                "Order map of {} (amplitude RMS, dB re maximum)",
                args.input.display()
            ),
            60.0,
        )?;
    }
    if let (Some(path), Some((t, v))) = (&args.speed_png, speed_series) {
        let mut chart = Chart::new(
            format!("Input-shaft speed (angle from the {source})"),
            "time [s]",
            "speed [Hz]",
        )
        .series(
            if tacholess.is_some() {
                "from the angle, 0.1 s windows"
            } else {
                ""
            },
            t,
            v,
            SeriesStyle::Line,
        );
        if let Some((s, e)) = &tacholess {
            let tr = &e.track;
            let t0 = feed_start_s;
            let x: Vec<f64> = tr.time_s.iter().map(|t| t + t0).collect();
            let band = |sign: f64| {
                tr.speed_hz
                    .iter()
                    .map(|v| v + sign * 2.0 * tr.speed_sd_hz)
                    .collect()
            };
            chart = chart
                .series(
                    format!(
                        "tacholess, order {} ridge, frames of {:.2} s",
                        s.ref_order, tr.frame_s
                    ),
                    x.clone(),
                    tr.speed_hz.clone(),
                    SeriesStyle::LinePoints,
                )
                .series("± 2 σ", x.clone(), band(1.0), SeriesStyle::Line)
                .series("", x, band(-1.0), SeriesStyle::Line);
        }
        write_chart(path, &chart)?;
    }
    let nyquist = 0.5 * fs;
    let freq_range = args.freq.map(|(lo, hi)| (lo, hi.min(nyquist)));
    if let Some((lo, hi)) = freq_range.filter(|(lo, hi)| lo >= hi) {
        return Err(CliError::usage(format!(
            "--freq {lo}:{hi}: the spectrum ends at fs/2 = {nyquist} Hz"
        )));
    }
    if let Some(path) = &args.frequency {
        let f = fspec.as_ref().ok_or_else(|| {
            CliError::data(format!("{input}: too short for a frequency spectrum"))
        })?;
        let (lo_bin, hi_bin) = freq_range.map_or((0, f.amplitude_rms.len()), |(lo, hi)| {
            let n = f.amplitude_rms.len();
            (
                ((lo / f.resolution_hz).floor() as usize).min(n),
                ((hi / f.resolution_hz).ceil() as usize + 1).min(n),
            )
        });
        let mut chart = spectrum_chart(
            format!(
                "Frequency spectrum ({} segments, {:.4} Hz resolution)",
                f.segments, f.resolution_hz
            ),
            "frequency [Hz]",
            &f.amplitude_rms[lo_bin..hi_bin],
            f.resolution_hz,
        );
        for s in &mut chart.series {
            s.x.iter_mut()
                .for_each(|x| *x += lo_bin as f64 * f.resolution_hz);
        }
        chart.x_range = freq_range;
        chart.markers = markers
            .iter()
            .map(|m| Marker {
                x: m.x * mean_hz,
                label: m.label.clone(),
            })
            .filter(|m| m.x <= nyquist)
            .collect();
        write_chart(path, &chart)?;
    }
    if let (Some(path), Some(t)) = (&args.track_png, &tracks) {
        let label = |o: f64| {
            orders
                .iter()
                .filter(|c| (c.order - o).abs() < 1e-9)
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join("/")
        };
        let name = |o: f64| match label(o) {
            l if l.is_empty() => format!("order {o}"),
            l => format!("order {o} ({l})"),
        };
        let mut by_time = Chart::new(
            format!(
                "Order tracks against time (frames of {} revolutions of travel)",
                t.revs_per_frame
            ),
            "time [s]",
            y_label.as_str(),
        );
        let mut by_speed = Chart::new(
            "Order tracks against speed (negative: backwards)",
            "input-shaft speed [Hz]",
            y_label.as_str(),
        );
        for (k, &o) in t.orders.iter().enumerate() {
            let amp: Vec<f64> = t.frames.iter().map(|f| f.amplitude_rms[k]).collect();
            let y = to_axis(amp, db);
            by_time = by_time.series(
                name(o),
                t.frames.iter().map(|f| f.time_s).collect(),
                y.clone(),
                SeriesStyle::LinePoints,
            );
            // Against speed: sorted by speed, so the line reads as a curve.
            let mut pts: Vec<(f64, f64)> = t
                .frames
                .iter()
                .map(|f| f.speed_hz)
                .zip(y)
                .filter(|(_, y)| y.is_finite())
                .collect();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            by_speed = by_speed.series(
                name(o),
                pts.iter().map(|p| p.0).collect(),
                pts.iter().map(|p| p.1).collect(),
                SeriesStyle::LinePoints,
            );
        }
        for c in [&mut by_time, &mut by_speed] {
            c.y_log = !db;
            c.y_db = db;
        }
        write_panels(
            path,
            &format!("Order tracks of {}", args.input.display()),
            &[by_time, by_speed],
            (1200, 1100),
        )?;
    }
    if let (Some(path), Some(m)) = (&args.rpm_map, &rpm) {
        let lines: Vec<Marker> = markers
            .iter()
            .filter(|m| order_range.is_none_or(|(lo, hi)| m.x >= lo && m.x <= hi))
            .cloned()
            .collect();
        write_rpm_map(
            path,
            m,
            freq_range.unwrap_or((0.0, nyquist)),
            &lines,
            &format!(
                "Frequency × speed map of {} ({:.2} Hz resolution; dB re maximum)",
                args.input.display(),
                m.resolution_hz
            ),
            60.0,
        )?;
    }
    if let (Some(path), Some(l)) = (&args.tsa_png, &localisation) {
        write_tsa_png(path, l, &machine.drive, &loc_settings)?;
    }
    Ok(())
}

/// A healthy reference recording, as `prepare` feeds it.
struct Reference {
    accel: Vec<f64>,
    angle: Vec<f64>,
    fs: f64,
    min_speed_hz: f64,
}

fn read_reference(
    path: &Path,
    args: &Args,
    channel: &str,
    drive_pins: u32,
) -> Result<Reference, CliError> {
    let rec = read_recording_with(
        path,
        args.fs,
        args.channels.as_deref(),
        &args.layout.layout(),
    )?;
    let accel = rec
        .accel
        .iter()
        .find(|c| c.name == channel)
        .or_else(|| (rec.accel.len() == 1).then(|| &rec.accel[0]))
        .ok_or_else(|| {
            CliError::usage(format!(
                "--tsa-reference {}: no channel `{channel}` (it has {})",
                path.display(),
                rec.accel
                    .iter()
                    .map(|c| c.column_name())
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
    let feed = prepare(
        path,
        args.tacho_ppr,
        args.counts_per_rev,
        args.layout.layout().angle_counts_per_rev().is_some(),
        &rec,
        accel,
        false,
        args.tacholess.settings(f64::from(drive_pins)),
    )?;
    let (mean, min, _) = feed.speed;
    if !(mean.is_finite() && mean > 0.0) {
        return Err(CliError::data(format!(
            "--tsa-reference {}: the shaft angle never advances",
            path.display()
        )));
    }
    Ok(Reference {
        fs: rec.sample_rate_hz,
        min_speed_hz: min.max(mean / 8.0),
        angle: feed.angle().to_vec(),
        accel: feed.recording.accel[0].values.clone(),
    })
}

/// The synchronous averages of a record over every period the families need.
fn record_averages(
    drive: &DriveGeometry,
    accel: &[f64],
    angle: &[f64],
    fs: f64,
    s: &LocalisationSettings,
) -> Result<RecordAverages, CliError> {
    let mut ps: Vec<usize> = periods(drive, s)
        .into_iter()
        .filter_map(|(_, p)| p.map(|p| p as usize))
        .collect();
    ps.sort_unstable();
    ps.dedup();
    average_record(accel, angle, fs, s.samples_per_rev, s.min_speed_hz, &ps)
        .map_err(|e| CliError::data(format!("synchronous averages: {e}")))
}

/// `localisation` of docs/reference.md §4: one object per tested family.
fn localisation_json(r: &LocalisationReport) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    for f in &r.families {
        let res = &f.residual;
        let loc = f.location.as_ref();
        out.insert(
            f.family.as_str().to_owned(),
            json!({
                "index": loc.map(|l| l.index),
                "candidates": loc.map(|l| l.candidates.clone()),
                "angle_deg": loc.map(|l| l.angle_deg),
                "confidence": loc.map(|l| l.confidence),
                "period_revs": f.period_revs,
                "averages": res.averages,
                "healthy": f.healthy,
                "energy_ratio": res.energy_ratio,
                "energy_limit": res.limit,
                "statistic": loc.map(|l| l.statistic),
                "limit": loc.map(|l| l.limit),
                "false_alarm": res.false_alarm,
                "residual_kurtosis": res.kurtosis,
                "significant": f.significant(),
            }),
        );
    }
    serde_json::Value::Object(out)
}

fn localisation_text(text: &mut String, r: &LocalisationReport) {
    if r.families.is_empty() {
        return;
    }
    let _ = writeln!(
        text,
        "synchronous averages ({} forward revolutions), the located part's innovation statistic against its limit:",
        r.revolutions
    );
    for f in &r.families {
        let res = &f.residual;
        let part = FaultSpec::position_key(f.family);
        let _ = write!(
            text,
            "  {:<14} period {:>3} rev  {:>4} averages  vs {:<15}  statistic {:>9.3}  limit {:>6.3}  energy {:>8.3}  kurtosis {:>6.2}",
            f.family.as_str(),
            f.period_revs,
            res.averages,
            f.healthy,
            f.location.as_ref().map_or(f64::NAN, |l| l.statistic),
            f.location.as_ref().map_or(f64::NAN, |l| l.limit),
            res.energy_ratio,
            res.kurtosis
        );
        match (&f.location, f.significant()) {
            (Some(l), true) => {
                let others = if l.candidates.len() > 1 {
                    format!(
                        " (or {}: same events)",
                        l.candidates[1..]
                            .iter()
                            .map(|c| c.to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                } else {
                    String::new()
                };
                let _ = writeln!(
                    text,
                    "  significant: {part} {}{others} at {:.1}°, confidence {:.2}",
                    l.index, l.angle_deg, l.confidence
                );
            }
            _ => {
                let _ = writeln!(text, "  not significant");
            }
        }
    }
}

/// The tested families' averages and residuals, one panel each, the located part's
/// events marked.
fn write_tsa_png(
    path: &Path,
    r: &LocalisationReport,
    drive: &DriveGeometry,
    s: &LocalisationSettings,
) -> Result<(), CliError> {
    if r.families.is_empty() {
        return Err(CliError::data(format!(
            "--tsa-png {}: no family could be tested (see the warnings)",
            path.display()
        )));
    }
    let mut charts = Vec::new();
    for f in &r.families {
        let k = s.samples_per_rev as f64;
        let x: Vec<f64> = (0..f.average.len()).map(|q| q as f64 / k * 360.0).collect();
        let mut title = format!(
            "{}: synchronous average over {} rev ({} averages) and residual vs {}",
            f.family.as_str(),
            f.period_revs,
            f.residual.averages,
            f.healthy
        );
        let mut markers = Vec::new();
        if let Some(l) = &f.location {
            let ls = LocaliseSettings {
                pin_offset_deg: s.pin_offset_deg,
                discs: if f.family == FaultKind::OutputRoller {
                    s.roller_discs
                } else if f.family == FaultKind::HousingPin {
                    s.pin_discs
                } else {
                    1
                },
                kinematics: s.kinematics,
                roller_defect: s.roller_defect,
                false_alarm: s.false_alarm,
            };
            let label = format!("{} {}", FaultSpec::position_key(f.family), l.index);
            for (i, a) in event_angles(drive, f.family, l.index, f.period_revs, &ls)
                .iter()
                .enumerate()
            {
                markers.push(Marker {
                    x: a.to_degrees(),
                    label: if i == 0 { label.clone() } else { String::new() },
                });
            }
            let _ = write!(
                title,
                "; {label}{}",
                if f.significant() {
                    ""
                } else {
                    " (not significant)"
                }
            );
        }
        let mut chart = Chart::new(
            title,
            "input angle in the period [deg]",
            "acceleration [input units]",
        )
        .series("average", x.clone(), f.average.clone(), SeriesStyle::Line)
        .series("residual", x, f.residual.samples.clone(), SeriesStyle::Line);
        chart.markers = markers;
        charts.push(chart);
    }
    let height = 420 * charts.len() as u32 + 60;
    write_panels(
        path,
        "Synchronous averages in the angle domain and the located part",
        &charts,
        (1400, height),
    )?;
    Ok(())
}

/// The unit the accelerometer's values are in: m/s² for CSV and MAT (the readers
/// convert g and mV with `--sensitivity`); a WAV's own units (m/s² in the float WAV
/// `simulate` writes, full scale in an integer one).
fn accel_unit(input: &Path) -> &'static str {
    let wav = input
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("wav"));
    if wav { "WAV units" } else { "m/s²" }
}

/// `indicators[]` of docs/reference.md §4, with `alert`, `danger` and `level` when judged.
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
                v["limit_source"] = json!(j.calibration.limit_source(&i.name).as_str());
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 11 item 3: a suspect's location where its family's localisation is
    /// significant, and only then.
    #[test]
    fn the_location_names_significant_suspects_only() {
        let located = [
            ("housing_pin", 7, true),
            ("disc_lobe", 3, false),
            ("output_roller", 12, true),
        ];
        let l = location_json(&["housing_pin", "disc_lobe"], located.into_iter());
        assert_eq!(l, json!({"housing_pin": 7}));
        assert_eq!(
            location_json(&["eccentric"], located.into_iter()),
            json!(null)
        );
    }

    #[test]
    fn a_constant_speed_has_its_mean_at_its_min_and_max() {
        let fs = 1000.0;
        let angle: Vec<f64> = (0..10_000).map(|i| TAU * 10.0 * i as f64 / fs).collect();
        let (mean, min, max) = speed_profile(&angle, fs);
        for v in [mean, min, max] {
            assert!((v - 10.0).abs() < 1e-9, "{mean} {min} {max}");
        }
    }

    #[test]
    fn the_mean_lies_between_the_window_speeds_for_any_profile() {
        // A sweep, a reversal and a dwell, at a rate whose windows do not divide the record.
        let fs = 997.0;
        let mut angle = vec![0.0];
        for i in 1..7_777 {
            let t = i as f64 / fs;
            let speed = 5.0 * (0.9 * t).sin() + if t > 5.0 { 0.0 } else { 2.0 };
            angle.push(angle[i - 1] + TAU * speed / fs);
        }
        let (mean, min, max) = speed_profile(&angle, fs);
        assert!(min <= mean && mean <= max, "{min} ≤ {mean} ≤ {max}");
        assert!(min >= 0.0);
    }

    /// Issue 14 item 5: the feed of an encoder record takes the record's columns instead
    /// of copying them, and is the feed `prepare` copies, to the bit; a tacho record
    /// (whose feed starts at the first pulse) is copied and the record left whole.
    #[test]
    fn the_feed_takes_the_whole_columns_and_copies_a_cut() {
        let fs = 1000.0;
        let n = 4000;
        let wrapped = |i: usize| (TAU * 3.0 * i as f64 / fs).rem_euclid(TAU);
        let record = |angle: bool| Recording {
            sample_rate_hz: fs,
            start_s: 0.5,
            accel: vec![
                AccelChannel {
                    name: "a".into(),
                    values: (0..n).map(|i| (i as f64 * 0.1).sin()).collect(),
                },
                AccelChannel {
                    name: "b".into(),
                    values: (0..n).map(|i| (i as f64 * 0.3).cos()).collect(),
                },
            ],
            angle_rad: angle.then(|| (0..n).map(wrapped).collect()),
            tacho_v: (!angle).then(|| {
                (0..n)
                    .map(|i| {
                        if (1.0..1.1).contains(&wrapped(i)) {
                            5.0
                        } else {
                            0.0
                        }
                    })
                    .collect()
            }),
            torque_nm: Some((0..n).map(|i| 10.0 + i as f64 * 1e-3).collect()),
        };
        let path = Path::new("r.csv");
        for angle in [true, false] {
            let original = record(angle);
            let copied = prepare(
                path,
                None,
                None,
                false,
                &original,
                &original.accel[1],
                true,
                None,
            )
            .expect("a feed");
            let mut rec = record(angle);
            let (taken, whole) =
                prepare_taking(path, None, None, false, &mut rec, 1, true, None).expect("a feed");
            assert_eq!(whole, angle, "an encoder feed holds every sample");
            assert_eq!(taken.recording, copied.recording);
            assert_eq!(taken.angle(), copied.angle());
            assert_eq!(
                (taken.first, taken.samples, taken.speed, taken.source),
                (copied.first, copied.samples, copied.speed, copied.source)
            );
            if whole {
                assert!(rec.accel[1].values.is_empty() && rec.torque_nm.is_none());
                assert_eq!(rec.accel[0], original.accel[0], "the other channel stays");
            } else {
                assert!(copied.first > 0, "the tacho feed starts at its first pulse");
                assert_eq!(rec, original, "nothing taken");
            }
        }
    }
}
