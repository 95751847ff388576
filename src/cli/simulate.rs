//! `cyclomon simulate`: the paper's signal model (§2.2) written to a recording, or with
//! `--publish` streamed over Zenoh (`cyclomon::service::source`, flags shared with `replay`).
//!
//! Settings come from the defaults (the paper's Table 2 without noise), then a scenario
//! file (`--scenario`), then the flags; the flags win. `--fault` adds faults to the
//! scenario's. `--snr-db inf` switches noise off. Every bad value fails with exit code 64
//! and names the flag (or the file and key) and the allowed range.

use std::path::{Path, PathBuf};
use std::time::Instant;

use cyclomon::drive::{DriveGeometry, FaultKind, FaultKinematics, RollerDefect};
use cyclomon::error::CliError;
use cyclomon::io::recording::Recording;
use cyclomon::io::write::{Format, wav_channel_map, write_recording};
use cyclomon::model::moves::MoveCycle;
use cyclomon::model::profile::PiecewiseLinear;
use cyclomon::model::scenario::parse_snr_db;
use cyclomon::model::simulator::{MAX_SAMPLES, Simulator};
use cyclomon::model::torque::{FrictionSpec, TorqueModel};
use cyclomon::service::source::SimSource;

use super::replay::PublishArgs;
use cyclomon::model::{
    Engine, EventTiming, FaultSpec, KernelSign, LoadWeighting, MotionProfile, Scenario, SimConfig,
    simulate,
};

#[derive(Debug, clap::Args)]
#[command(after_help = "Examples:\n  \
    cyclomon simulate --scenario configs/scenarios/table2.toml --out table2.csv\n  \
    cyclomon simulate --speed 4 --snr-db inf --fault housing_pin:discs=3:severity=0.5:onset=10 --out pin.wav")]
pub struct Args {
    /// Scenario file (TOML, e.g. configs/scenarios/table2.toml); flags override it.
    #[arg(long, value_name = "FILE")]
    scenario: Option<PathBuf>,
    /// Drive description (TOML); default: the scenario's, else the embedded FCA 25 G29.
    #[arg(long, value_name = "FILE")]
    drive: Option<PathBuf>,
    /// Constant input-shaft speed [Hz]; negative turns backwards.
    #[arg(
        long,
        value_name = "HZ",
        conflicts_with = "profile",
        allow_negative_numbers = true
    )]
    speed: Option<f64>,
    /// Speed profile: a CSV `time_s,speed_hz`, piecewise linear, held after the last row.
    #[arg(long, value_name = "FILE", conflicts_with = "moves")]
    profile: Option<PathBuf>,
    /// A robot joint's motion: point-to-point moves of REVS input revolutions at up to
    /// HZ, accelerating at A Hz/s (a trapezoid; with `jerk=J` Hz/s², an S-curve), each
    /// followed by a dwell of S seconds, back and forth (`one-way`: always forward),
    /// e.g. `revs=5,speed=4,accel=20,jerk=400,dwell=1`.
    #[arg(
        long,
        value_name = "revs=REVS,speed=HZ,accel=A[,jerk=J][,dwell=S][,one-way]",
        conflicts_with = "speed",
        value_parser = parse_moves
    )]
    moves: Option<MoveCycle>,
    /// Input torque M_in [N·m].
    #[arg(long, value_name = "NM", allow_negative_numbers = true)]
    torque: Option<f64>,
    /// Factor on every friction coefficient (worn parts, degraded lubricant; 1 healthy,
    /// up to 5): the torque column becomes the input torque of a drive under a constant
    /// output load at that friction (with 0.5 % noise), overriding the scenario's
    /// `[friction] scale`. Without it and without a `[friction]` table the torque is the
    /// constant --torque.
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    friction_scale: Option<f64>,
    /// A fault, repeatable: KIND[:discs=N][:severity=X][:onset=S][:pin=N|:lobe=N|:roller=N],
    /// KIND one of housing_pin, disc_lobe, output_roller. Severity 1 = the largest
    /// contact force. pin/lobe/roller: which part is damaged (1-based; at input angle 0
    /// disc 1's eccentricity points at pin 1, docs/localisation.md); default 1. `none`
    /// (alone): a healthy drive, also over a scenario's faults (as `demo --fault none`).
    #[arg(long, value_name = "SPEC")]
    fault: Vec<String>,
    /// Natural frequency f_n of the SDOF kernel [Hz].
    #[arg(long = "fn", value_name = "HZ", allow_negative_numbers = true)]
    natural_hz: Option<f64>,
    /// Damping ratio ζ, 0 < ζ < 1.
    #[arg(long, value_name = "Z", allow_negative_numbers = true)]
    zeta: Option<f64>,
    /// Stiffness k [N/m] (a scale of the model units).
    #[arg(long, value_name = "N_PER_M", allow_negative_numbers = true)]
    k: Option<f64>,
    /// Sample rate f_s [Hz].
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    fs: Option<f64>,
    /// Record length n [samples].
    #[arg(
        long,
        value_name = "N",
        conflicts_with = "seconds",
        allow_negative_numbers = true
    )]
    samples: Option<i64>,
    /// Record length [s].
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    seconds: Option<f64>,
    /// Kernel length n_s ≤ n [samples] (default n_s = n).
    #[arg(long, value_name = "N", allow_negative_numbers = true)]
    filter_samples: Option<i64>,
    /// Signal-to-noise ratio [dB] of white Gaussian noise; `inf` for none.
    #[arg(long, value_name = "DB", allow_negative_numbers = true)]
    snr_db: Option<String>,
    /// Seed of the noise generator (same seed, same file).
    #[arg(long, value_name = "N", allow_negative_numbers = true)]
    seed: Option<u64>,
    /// Event timing between samples: first_after (paper), nearest, linear, exact.
    #[arg(long, value_name = "RULE")]
    timing: Option<EventTiming>,
    /// Load weighting: simplified (paper §4.1, constant) or full (§3 loads at each event's crank angle).
    #[arg(long, value_name = "W")]
    weighting: Option<LoadWeighting>,
    /// Fault kinematics: kinematic (corrected, default) or paper (Eq. 7, 8, 10 as printed).
    #[arg(long, value_name = "K")]
    kinematics: Option<FaultKinematics>,
    /// Use Eq. 16's printed sign C = +2ζ instead of the corrected −2ζ.
    #[arg(long)]
    paper_sign: bool,
    /// Add the δ term of h'' that Eq. 15 leaves out (model-spec §3; off as in the paper).
    #[arg(long)]
    delta_term: bool,
    /// An output-roller defect on a free sleeve (order × (1 + e/r_r)) rather than a fixed pin.
    #[arg(long)]
    free_sleeve: bool,
    /// Convolution engine: auto, fft, recursion.
    #[arg(long, value_name = "E")]
    engine: Option<Engine>,
    /// Output recording: FILE.csv (time_s,accel_m_s2,angle_rad,torque_nm), FILE.wav
    /// (32-bit float, channels accel,angle,torque; angle wrapped to [0, 2π)), FILE.mat
    /// (MATLAB level 5: double vectors of those names, sample_rate_hz, start_s) or
    /// FILE.tdms (NI TDMS: group `cyclomon`, f64 channels of those names with
    /// wf_increment, wf_start_offset and unit_string).
    #[arg(
        long,
        value_name = "FILE",
        required_unless_present = "publish",
        conflicts_with = "publish"
    )]
    out: Option<PathBuf>,
    /// Publish the stream over Zenoh instead of writing a file (until --seconds/--samples
    /// of stream time, or Ctrl-C); needs --machine.
    #[arg(long)]
    publish: bool,
    #[command(flatten)]
    publishing: PublishArgs,
    /// Print nothing on success.
    #[arg(long, short)]
    quiet: bool,
}

/// Maps a configuration key to the flag that sets it, for error messages.
fn flag_of(key: &str) -> &str {
    match key {
        "fs_hz" => "--fs",
        "samples" => "--samples/--seconds",
        "filter_samples" => "--filter-samples",
        "sdof.natural_hz" => "--fn",
        "sdof.damping_ratio" => "--zeta",
        "sdof.stiffness_n_per_m" => "--k",
        "torque_nm" => "--torque",
        "profile" => "--speed/--profile/--moves",
        "noise.snr_db" => "--snr-db",
        "timing" => "--timing",
        "engine" => "--engine",
        k if k.starts_with("faults") => "--fault",
        k => k,
    }
}

fn read_text(p: &Path) -> std::io::Result<String> {
    std::fs::read_to_string(p)
}

/// Parses `KIND[:discs=N][:severity=X][:onset=S][:pin=N|:lobe=N|:roller=N]`.
fn parse_fault(spec: &str, drive: &DriveGeometry) -> Result<FaultSpec, CliError> {
    let bad = |m: String| CliError::usage(format!("--fault {spec}: {m}"));
    let mut parts = spec.split(':');
    let kind: FaultKind = parts.next().unwrap_or("").parse().map_err(bad)?;
    let mut f = FaultSpec {
        kind,
        discs: 1,
        severity: 1.0,
        onset_s: 0.0,
        position: 1,
    };
    for p in parts {
        let (key, value) = p.split_once('=').ok_or_else(|| {
            bad(format!(
                "`{p}`: expected key=value (discs, severity, onset, {})",
                FaultSpec::position_key(kind)
            ))
        })?;
        match key {
            "discs" => {
                f.discs = value
                    .parse::<u32>()
                    .ok()
                    .filter(|d| (1..=drive.discs).contains(d))
                    .ok_or_else(|| bad(format!("discs={value}: allowed 1 to {}", drive.discs)))?
            }
            "severity" => {
                f.severity = value
                    .parse::<f64>()
                    .ok()
                    .filter(|s| s.is_finite() && *s >= 0.0 && *s <= 1e6)
                    .ok_or_else(|| {
                        bad(format!(
                            "severity={value}: allowed 0 to 1e6 (1 = the largest contact force)"
                        ))
                    })?
            }
            "onset" => {
                f.onset_s = value
                    .parse::<f64>()
                    .ok()
                    .filter(|s| s.is_finite() && *s >= 0.0)
                    .ok_or_else(|| bad(format!("onset={value}: allowed a time ≥ 0 s")))?
            }
            k if k == FaultSpec::position_key(kind) => {
                let parts = drive.part_count(kind);
                f.position = value
                    .parse::<u32>()
                    .ok()
                    .filter(|n| (1..=parts).contains(n))
                    .ok_or_else(|| {
                        bad(format!(
                            "{k}={value}: allowed 1 to {parts} (the drive's {k}s, counted \
                             from pin 1 at input angle 0)"
                        ))
                    })?
            }
            other => {
                return Err(bad(format!(
                    "unknown key `{other}` (allowed for {kind}: discs, severity, onset, {})",
                    FaultSpec::position_key(kind)
                )));
            }
        }
    }
    Ok(f)
}

/// What `resolve` gives: the drive, the model, a label and the friction of the torque
/// streams (None: a constant input torque).
type Resolved = (DriveGeometry, SimConfig, String, Option<FrictionSpec>);

/// Resolves defaults ← scenario ← flags into a validated configuration.
fn resolve(args: &Args) -> Result<Resolved, CliError> {
    let load_drive = |p: &Path| cyclomon::io::read_drive(p).map_err(CliError::from);
    // The drive is needed to validate the scenario; a scenario's own `drive` key is
    // honoured when --drive is absent.
    let (drive, mut cfg, label, mut friction) = match &args.scenario {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| {
                CliError::data(format!("{}: cannot read the scenario: {e}", path.display()))
            })?;
            let drive0 = match &args.drive {
                Some(p) => load_drive(p)?,
                None => DriveGeometry::fca25g29(),
            };
            let sc = Scenario::from_toml_str(&text, path, &drive0, &read_text)?;
            let drive = match (&args.drive, &sc.drive) {
                (None, Some(p)) => {
                    let d = load_drive(p)?;
                    // Re-validate against the scenario's own drive.
                    Scenario::from_toml_str(&text, path, &d, &read_text)?;
                    d
                }
                _ => drive0,
            };
            let label = if sc.description.is_empty() {
                path.display().to_string()
            } else {
                sc.description.clone()
            };
            (drive, sc.config, label, sc.friction)
        }
        None => {
            let drive = match &args.drive {
                Some(p) => load_drive(p)?,
                None => DriveGeometry::fca25g29(),
            };
            let cfg = SimConfig {
                snr_db: None,
                ..SimConfig::table2()
            };
            (drive, cfg, "Table 2 defaults".to_owned(), None)
        }
    };
    if let Some(x) = args.friction_scale {
        let spec = FrictionSpec {
            scale: x,
            ..friction.unwrap_or_default()
        };
        spec.validate()
            .map_err(|e| CliError::usage(format!("--friction-scale {x:?}: {}", e.allowed)))?;
        friction = Some(spec);
    }
    let usage = |flag: &str, value: String, allowed: &str| {
        CliError::usage(format!("{flag} {value}: {allowed}"))
    };
    if let Some(v) = args.fs {
        cfg.fs_hz = v;
    }
    if !(cfg.fs_hz.is_finite() && cfg.fs_hz > 0.0) {
        return Err(usage(
            "--fs",
            format!("{:?}", cfg.fs_hz),
            "allowed: a rate > 0 Hz",
        ));
    }
    if let Some(n) = args.samples {
        if n < 1 || n as u64 > MAX_SAMPLES {
            return Err(usage(
                "--samples",
                format!("{:?}", n),
                &format!("allowed: 1 to {MAX_SAMPLES}"),
            ));
        }
        cfg.samples = n as u64;
    }
    if let Some(s) = args.seconds {
        let n = (s * cfg.fs_hz).round();
        if !(s.is_finite() && n >= 1.0 && n <= MAX_SAMPLES as f64) {
            return Err(usage(
                "--seconds",
                format!("{:?}", s),
                &format!("allowed: at least one sample and at most {MAX_SAMPLES} samples"),
            ));
        }
        cfg.samples = n as u64;
    }
    if let Some(ns) = args.filter_samples {
        if ns < 1 || ns as u64 > cfg.samples {
            return Err(usage(
                "--filter-samples",
                format!("{:?}", ns),
                &format!("allowed: 1 to the record length {} (n_s ≤ n)", cfg.samples),
            ));
        }
        cfg.filter_samples = Some(ns as u64);
    } else if cfg.filter_samples.is_some_and(|ns| ns > cfg.samples) {
        // A shorter record than the scenario's: keep n_s ≤ n.
        cfg.filter_samples = Some(cfg.samples);
    }
    if let Some(v) = args.speed {
        cfg.profile = MotionProfile::Constant { speed_hz: v };
    }
    if let Some(m) = &args.moves {
        cfg.profile = MotionProfile::Moves(m.clone());
    }
    if let MotionProfile::Moves(m) = &cfg.profile
        && !m.reaches_cruise()
    {
        eprintln!("cyclomon simulate: note: {}", m.describe());
    }
    if let Some(p) = &args.profile {
        let text = std::fs::read_to_string(p).map_err(|e| {
            CliError::data(format!("{}: cannot read the profile: {e}", p.display()))
        })?;
        let prof = PiecewiseLinear::from_csv_str(&text)
            .map_err(|e| CliError::data(format!("{}: {e}", p.display())))?;
        cfg.profile = MotionProfile::Piecewise(prof);
    }
    if let Some(v) = args.torque {
        cfg.torque_nm = v;
    }
    if let Some(v) = args.natural_hz {
        cfg.sdof.natural_hz = v;
    }
    if let Some(v) = args.zeta {
        cfg.sdof.damping_ratio = v;
    }
    if let Some(v) = args.k {
        cfg.sdof.stiffness_n_per_m = v;
    }
    if args.paper_sign {
        cfg.sdof.sign = KernelSign::Paper;
    }
    if args.delta_term {
        cfg.delta_term = true;
    }
    if args.free_sleeve {
        cfg.roller_defect = RollerDefect::FreeSleeve;
    }
    if let Some(s) = &args.snr_db {
        cfg.snr_db = parse_snr_db(s).map_err(|a| usage("--snr-db", s.clone(), &a))?;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if let Some(t) = args.timing {
        cfg.timing = t;
    }
    if let Some(w) = args.weighting {
        cfg.weighting = w;
    }
    if let Some(k) = args.kinematics {
        cfg.kinematics = k;
    }
    if let Some(e) = args.engine {
        cfg.engine = e;
    }
    if args.fault.iter().any(|f| f == "none") {
        if args.fault.len() > 1 {
            return Err(CliError::usage(format!(
                "--fault none: a healthy drive has no other fault (given: {}); drop `none` or \
                 the others",
                args.fault.join(", ")
            )));
        }
        cfg.faults.clear();
    }
    for spec in args.fault.iter().filter(|f| *f != "none") {
        cfg.faults.push(parse_fault(spec, &drive)?);
    }
    cfg.validate(&drive).map_err(|e| {
        let origin = match &args.scenario {
            Some(p) => format!(" (from the flags or {})", p.display()),
            None => String::new(),
        };
        CliError::usage(format!(
            "{} = {}{origin}: {}",
            flag_of(e.key),
            e.value,
            e.allowed
        ))
    })?;
    Ok((drive, cfg, label, friction))
}

/// The torque model of `friction` for the resolved configuration.
fn torque_model(
    drive: &DriveGeometry,
    cfg: &SimConfig,
    friction: FrictionSpec,
) -> Result<TorqueModel, CliError> {
    TorqueModel::new(drive, friction, cfg.torque_nm, cfg.fs_hz).map_err(|e| {
        let key = if e.key == "friction.scale" {
            "--friction-scale (or friction.scale)"
        } else {
            e.key
        };
        CliError::usage(format!("{key} = {}: {}", e.value, e.allowed))
    })
}

pub fn run(args: Args) -> Result<(), CliError> {
    if args.publish {
        return run_publish(args);
    }
    let out = args.out.clone().unwrap_or_default();
    let format = Format::from_path(&out).ok_or_else(|| {
        CliError::usage(format!(
            "--out {}: the file name must end in .csv, .wav, .mat or .tdms",
            out.display()
        ))
    })?;
    let (drive, cfg, label, friction) = resolve(&args)?;
    let mut torque = friction
        .map(|f| torque_model(&drive, &cfg, f))
        .transpose()?;
    let t0 = Instant::now();
    let sim = simulate(&drive, &cfg).map_err(|e| CliError::usage(e.to_string()))?;
    let engine = sim.engine;
    let (n, sigma) = (sim.accel.len(), sim.noise_sigma);
    let t_sim = t0.elapsed();
    let mut input_torque = Vec::new();
    if let Some(m) = torque.as_mut() {
        m.fill(&sim.angle_rad, &mut input_torque);
    }
    let mut rec = Recording::from(sim);
    if torque.is_some() {
        rec.torque_nm = Some(input_torque);
    }
    let map = wav_channel_map(&rec);
    write_recording(&rec, &out)?;
    if !args.quiet {
        let noise = match cfg.snr_db {
            Some(s) => format!("SNR {s} dB (σ = {sigma:.4e}, seed {})", cfg.seed),
            None => "no noise".into(),
        };
        let channels = match format {
            Format::Csv | Format::Mat | Format::Tdms => String::new(),
            Format::Wav => format!(", channels {map}"),
        };
        eprintln!(
            "cyclomon simulate: {label}: {n} samples at {} Hz ({:.3} s), {} fault(s), {noise}, \
             {engine:?} engine in {:.1} ms → {}{channels}",
            cfg.fs_hz,
            n as f64 / cfg.fs_hz,
            cfg.faults.len(),
            t_sim.as_secs_f64() * 1e3,
            out.display()
        );
        if let Some(m) = &torque {
            let end = n as f64 / cfg.fs_hz;
            eprintln!(
                "cyclomon simulate: torque: output load {:.3} N·m, friction ×{} from {} s (ramp {} s), model η {:.4} at the start and {:.4} at the end, noise {} %",
                m.output_torque_nm(),
                m.spec().scale,
                m.spec().onset_s,
                m.spec().ramp_s,
                m.efficiency_at(0.0),
                m.efficiency_at(end),
                100.0 * m.spec().noise
            );
        }
    }
    Ok(())
}

/// `--publish`: the streaming simulator paced onto Zenoh, of a drive that **has been
/// running** ([`Simulator::new_running`], as `cyclomon demo`): a live stream is a machine
/// already turning, so it carries no start-up ringing of the resonance, which the file
/// mode keeps (its records start at rest, as the paper's do).
fn run_publish(args: Args) -> Result<(), CliError> {
    let machine = args.publishing.checked_machine()?;
    args.publishing.checked_rate()?;
    let (drive, cfg, label, friction) = resolve(&args)?;
    let torque = friction
        .map(|f| torque_model(&drive, &cfg, f))
        .transpose()?;
    let sim = Simulator::new_running(&drive, &cfg)
        .map_err(|e| CliError::usage(format!("{} = {}: {}", flag_of(e.key), e.value, e.allowed)))?;
    let limit = (args.seconds.is_some() || args.samples.is_some()).then_some(cfg.samples);
    let mut source = SimSource::new(sim, limit);
    if let Some(m) = torque {
        source = source.with_torque(m);
    }
    super::replay::run_publish(
        &args.publishing,
        &machine,
        Box::new(source),
        vec![args.publishing.channel.clone()],
        "simulate",
        &label,
        args.quiet,
    )
}

/// `--moves revs=REVS,speed=HZ,accel=A[,jerk=J][,dwell=S][,one-way]`.
fn parse_moves(spec: &str) -> Result<MoveCycle, String> {
    let (mut revs, mut speed, mut accel) = (None, None, None);
    let (mut jerk, mut dwell, mut back_and_forth) = (None, 0.0, true);
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        if part == "one-way" {
            back_and_forth = false;
            continue;
        }
        let Some((key, value)) = part.split_once('=') else {
            return Err(format!(
                "`{part}`: expected KEY=VALUE (revs, speed, accel, jerk, dwell) or `one-way`"
            ));
        };
        let v: f64 = value
            .trim()
            .parse()
            .map_err(|_| format!("{key}={value}: not a number"))?;
        match key.trim() {
            "revs" => revs = Some(v),
            "speed" => speed = Some(v),
            "accel" => accel = Some(v),
            "jerk" => jerk = Some(v),
            "dwell" => dwell = v,
            other => {
                return Err(format!(
                    "unknown key `{other}`: the keys are revs, speed, accel, jerk, dwell and one-way"
                ));
            }
        }
    }
    let need = |v: Option<f64>, k: &str| v.ok_or_else(|| format!("`{k}=` is required"));
    MoveCycle::new(
        need(revs, "revs")?,
        need(speed, "speed")?,
        need(accel, "accel")?,
        jerk,
        dwell,
        back_and_forth,
    )
    .map_err(|e| e.to_string())
}
