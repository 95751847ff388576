//! The measured diagnostic power of cyclomon's component alarms (issue 11 item 4;
//! docs/diagnostic-power.md): detection probability, right-suspect rate and located part
//! against fault severity, per fault family, at SNR 0, 10 and 20 dB at variable speed,
//! against the old per-order alarms on the same runs, and the false alarms of long healthy
//! runs. The work is in `cyclomon::pipeline::power`; this is its command line and its
//! outputs.
//!
//! ```sh
//! cargo run --release --example diagnostic_power -- [--quick] [--out DIR] [--runs N]
//!     [--snrs 0,10,20] [--healthy-blocks N] [--threads N] [--families a,b] [--no-localise]
//! ```
//!
//! Every run's severity ladder stands on its own damaged part's +6 dB severity at SNR
//! 10 dB (`pipeline::power::six_db_per_position`). Writes into DIR (default
//! `target/diagnostic-power`): `points.csv` (one row per family × SNR × ladder step),
//! `trials.csv` (every run), `six_db.csv` (the +6 dB severities per part),
//! `healthy.json` (the false-alarm count with its 95 % Clopper–Pearson interval), `table.md`
//! and the plots `diagnostic-power-detection.png` and `diagnostic-power-suspect.png`.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use cyclomon::io::plot::{Chart, SeriesStyle, write_panels};
use cyclomon::model::profile::MotionProfile;
use cyclomon::pipeline::power::{
    Family, HealthyRun, PowerSettings, SixDbFamily, Trial, TrialSpec, healthy_level, rate,
    run_healthy, run_localisation_trial, run_parallel, run_trial, six_db_per_position,
    trial_position,
};
use cyclomon::service::config::Settings;

/// The SNRs studied by default [dB].
const SNRS_DB: [f64; 3] = [0.0, 10.0, 20.0];

/// The SNR of the targets, of the healthy runs and of the localisation, and whose +6 dB
/// severity every ladder stands on [dB].
const TARGET_SNR_DB: f64 = 10.0;

struct Args {
    quick: bool,
    out: PathBuf,
    runs: usize,
    /// `None`: the default (10 000, 400 with `--quick`); 0: no healthy runs.
    healthy_blocks: Option<u64>,
    snrs: Vec<f64>,
    threads: usize,
    families: Vec<Family>,
    localise: bool,
    localise_only: bool,
    healthy_locations: usize,
    fs_hz: f64,
    speed_depth: f64,
    speed_period_s: f64,
}

const USAGE: &str = "usage: diagnostic_power [--quick] [--out DIR] [--runs N] \
    [--snrs 0,10,20] [--healthy-blocks N (0: none)] [--threads N] [--families housing_pin_1disc,housing_pin_alldiscs,disc_lobe,output_roller] \
    [--no-localise] [--localise-only] [--healthy-locations N] [--fs HZ] \
    [--speed-depth-percent P] [--speed-period-s S]";

fn parse() -> Result<Args, String> {
    let mut a = Args {
        quick: false,
        out: PathBuf::from("target/diagnostic-power"),
        runs: 0,
        healthy_blocks: None,
        snrs: SNRS_DB.to_vec(),
        threads: std::thread::available_parallelism().map_or(2, |n| n.get()),
        families: Family::ALL.to_vec(),
        localise: true,
        localise_only: false,
        healthy_locations: 0,
        fs_hz: 5120.0,
        speed_depth: 0.2,
        speed_period_s: 8.0,
    };
    let mut it = std::env::args().skip(1);
    let num = |flag: &str, v: Option<String>| -> Result<u64, String> {
        let v = v.ok_or_else(|| format!("{flag} needs a value; {USAGE}"))?;
        v.parse::<u64>()
            .ok()
            .filter(|&n| n > 0)
            .ok_or_else(|| format!("{flag} {v}: must be a whole number > 0"))
    };
    while let Some(flag) = it.next() {
        match flag.as_str() {
            "--quick" => a.quick = true,
            "--no-localise" => a.localise = false,
            "--localise-only" => a.localise_only = true,
            "--healthy-locations" => {
                a.healthy_locations = num("--healthy-locations", it.next())? as usize
            }
            "--out" => {
                a.out = it
                    .next()
                    .map(PathBuf::from)
                    .ok_or_else(|| format!("--out needs a directory; {USAGE}"))?
            }
            "--fs" => a.fs_hz = num("--fs", it.next())? as f64,
            "--speed-period-s" => a.speed_period_s = num("--speed-period-s", it.next())? as f64,
            "--speed-depth-percent" => {
                let v = it
                    .next()
                    .ok_or_else(|| format!("--speed-depth-percent needs a value; {USAGE}"))?;
                a.speed_depth = v
                    .parse::<f64>()
                    .ok()
                    .filter(|d| (0.0..=50.0).contains(d))
                    .ok_or_else(|| format!("--speed-depth-percent {v}: must be 0 to 50"))?
                    / 100.0;
            }
            "--runs" => a.runs = num("--runs", it.next())? as usize,
            "--healthy-blocks" => {
                let v = it
                    .next()
                    .ok_or_else(|| format!("--healthy-blocks needs a value; {USAGE}"))?;
                a.healthy_blocks = Some(v.parse::<u64>().map_err(|_| {
                    format!("--healthy-blocks {v}: must be a whole number (0: no healthy runs)")
                })?);
            }
            "--snrs" => {
                let v = it
                    .next()
                    .ok_or_else(|| format!("--snrs needs a list of dB, e.g. 0,10,20; {USAGE}"))?;
                a.snrs = parse_snrs(&v)?;
            }
            "--threads" => a.threads = num("--threads", it.next())? as usize,
            "--families" => {
                let v = it
                    .next()
                    .ok_or_else(|| format!("--families needs a list; {USAGE}"))?;
                a.families = v
                    .split(',')
                    .map(|f| f.trim().parse::<Family>())
                    .collect::<Result<_, _>>()
                    .map_err(|e| format!("--families: {e}"))?;
            }
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument `{other}`; {USAGE}")),
        }
    }
    if a.runs == 0 {
        a.runs = if a.quick { 4 } else { 20 };
    }
    if a.localise_only && !a.localise {
        return Err(format!(
            "--localise-only and --no-localise exclude each other; {USAGE}"
        ));
    }
    if a.healthy_locations == 0 {
        a.healthy_locations = a.runs;
    }
    if a.healthy_blocks.is_none() {
        a.healthy_blocks = Some(if a.quick { 400 } else { 10_000 });
    }
    Ok(a)
}

/// `--snrs`: comma-separated SNRs [dB], each from −20 to 60, sorted, repeats dropped.
fn parse_snrs(v: &str) -> Result<Vec<f64>, String> {
    let mut snrs = v
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .ok()
                .filter(|d| (-20.0..=60.0).contains(d))
                .ok_or_else(|| {
                    format!("--snrs {v}: `{}` is not an SNR from -20 to 60 dB", x.trim())
                })
        })
        .collect::<Result<Vec<f64>, String>>()?;
    snrs.sort_by(f64::total_cmp);
    snrs.dedup();
    Ok(snrs)
}

/// The study's settings: the daemon's embedded default machine (FCA 25 at 4 Hz, 20 N·m,
/// model-calibrated limits, R = 87), streamed at `--fs` (5120 Hz) with the speed swinging
/// ±`--speed-depth-percent` (20 %) around 4 Hz every `--speed-period-s` (8 s).
fn settings(a: &Args) -> Result<PowerSettings, String> {
    let s = Settings::defaults().map_err(|e| e.to_string())?;
    Ok(PowerSettings {
        analysis: s.analysis.clone(),
        thresholds: s.thresholds.clone(),
        alarms: s.alarms.clone(),
        machine: s.machines[0].clone(),
        fs_hz: a.fs_hz,
        profile: if a.speed_depth > 0.0 {
            MotionProfile::Sine {
                mean_hz: MEAN_HZ,
                amplitude_hz: a.speed_depth * MEAN_HZ,
                frequency_hz: 1.0 / a.speed_period_s,
            }
        } else {
            MotionProfile::Constant { speed_hz: MEAN_HZ }
        },
        mean_speed_hz: MEAN_HZ,
        warmup_blocks: 4,
        window_blocks: 10,
        localise: a.localise,
        localise_false_alarm: 1e-3,
    })
}

const MEAN_HZ: f64 = 4.0;

/// Severity offsets [dB of severity, 20·log10] around the +6 dB severity at SNR 10 dB.
fn ladder(quick: bool) -> Vec<f64> {
    if quick {
        vec![-12.0, 0.0, 12.0]
    } else {
        vec![-18.0, -12.0, -6.0, 0.0, 6.0, 12.0, 18.0]
    }
}

/// One family × SNR × ladder step: its runs, each at its own part's severity.
struct Point {
    family: Family,
    snr_db: f64,
    offset_db: f64,
    trials: Vec<Trial>,
}

impl Point {
    /// The smallest and the largest severity of its runs.
    fn severities(&self) -> (f64, f64) {
        self.trials
            .iter()
            .map(|t| t.spec.severity)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            })
    }
    fn n(&self) -> u64 {
        self.trials.len() as u64
    }
    fn count(&self, f: impl Fn(&Trial) -> bool) -> u64 {
        self.trials.iter().filter(|t| f(t)).count() as u64
    }
    fn p_detect(&self) -> f64 {
        self.count(Trial::detected) as f64 / self.n() as f64
    }
    fn p_old(&self) -> f64 {
        self.count(Trial::old_detected) as f64 / self.n() as f64
    }
    /// Right first suspect among the detected runs (NaN with none).
    fn right_first(&self) -> f64 {
        let d = self.count(Trial::detected);
        self.count(Trial::right_first) as f64 / d as f64
    }
    fn right_named(&self) -> f64 {
        let d = self.count(Trial::detected);
        self.count(Trial::right_named) as f64 / d as f64
    }
    /// Located right among the runs the localisation could test.
    fn located(&self) -> (u64, f64) {
        let tested = self.count(|t| t.location.is_some());
        let right = self.count(|t| t.located_right() == Some(true));
        (tested, right as f64 / tested as f64)
    }
    fn mean_detect_block(&self) -> f64 {
        let b: Vec<f64> = self
            .trials
            .iter()
            .filter_map(|t| t.detected_block.map(|b| b as f64))
            .collect();
        b.iter().sum::<f64>() / b.len() as f64
    }
    fn mean_rise_db(&self) -> f64 {
        let v: Vec<f64> = self
            .trials
            .iter()
            .map(|t| t.order_rise_db)
            .filter(|v| v.is_finite())
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn f3(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.3}")
    } else {
        "–".into()
    }
}

/// A range of severities: one figure when it is one value.
fn range3(lo: f64, hi: f64) -> String {
    if !(lo.is_finite() && hi.is_finite()) {
        "—".into()
    } else if hi <= lo * 1.0005 {
        format!("{lo:.3}")
    } else {
        format!("{lo:.3}–{hi:.3}")
    }
}

fn f2(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.2}")
    } else {
        "–".into()
    }
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err((code, e)) => {
            eprintln!("diagnostic_power: {e}");
            ExitCode::from(code)
        }
    }
}

fn run() -> Result<(), (u8, String)> {
    let args = parse().map_err(|e| (64, e))?;
    let fail = |e: String| (70u8, e);
    std::fs::create_dir_all(&args.out)
        .map_err(|e| (73, format!("--out {}: {e}", args.out.display())))?;
    let t0 = Instant::now();
    let s = settings(&args).map_err(fail)?;
    // The SNRs searched: those studied and the target's, on whose +6 dB severity the
    // ladders stand.
    let mut search_snrs = args.snrs.clone();
    if !search_snrs.contains(&TARGET_SNR_DB) {
        search_snrs.push(TARGET_SNR_DB);
        search_snrs.sort_by(f64::total_cmp);
    }
    let ref_k = search_snrs
        .iter()
        .position(|&x| x == TARGET_SNR_DB)
        .expect("the target SNR is searched");
    let sigmas: Vec<f64> = search_snrs
        .iter()
        .map(|&snr| s.noise_sigma(snr))
        .collect::<Result<_, _>>()
        .map_err(fail)?;
    let sigma_of = |snr: f64| {
        sigmas[search_snrs
            .iter()
            .position(|&x| x == snr)
            .expect("searched")]
    };
    let healthy_blocks = args.healthy_blocks.unwrap_or(0);
    eprintln!(
        "diagnostic_power: {} Hz, speed {MEAN_HZ} Hz ± {} % every {} s, R = {}, \
         {} runs per point, {} healthy blocks, {} threads; noise σ {:?} for SNR {:?} dB",
        args.fs_hz,
        args.speed_depth * 100.0,
        args.speed_period_s,
        s.analysis.revs_per_block,
        args.runs,
        healthy_blocks,
        args.threads,
        sigmas,
        search_snrs
    );

    // The +6 dB severities: healthy levels at each SNR, then the noise-free search per
    // damaged part, for the parts the runs draw.
    let level_jobs: Vec<(Family, usize)> = args
        .families
        .iter()
        .flat_map(|&f| (0..search_snrs.len()).map(move |k| (f, k)))
        .collect();
    let levels = run_parallel(
        &level_jobs,
        args.threads,
        &|&(f, k)| healthy_level(&s, f, sigmas[k], 20),
        &|_, _| {},
    );
    let mut six: Vec<SixDbFamily> = Vec::new();
    for &f in &args.families {
        let h: Vec<f64> = level_jobs
            .iter()
            .zip(&levels)
            .filter(|((g, _), _)| *g == f)
            .map(|(_, l)| l.clone())
            .collect::<Result<_, _>>()
            .map_err(|e| fail(format!("{}: {e}", f.as_str())))?;
        let parts: Vec<u32> = (0..args.runs)
            .map(|run| trial_position(&s, f, 1000 + run as u64))
            .collect();
        let t = Instant::now();
        let r = six_db_per_position(&s, f, &h, &parts, args.threads).map_err(fail)?;
        for (k, snr) in search_snrs.iter().enumerate() {
            let (lo, hi) = r.range(k);
            eprintln!(
                "diagnostic_power: {}: +6 dB severity {} at SNR {snr} dB over {} parts{}",
                f.as_str(),
                range3(lo, hi),
                r.positions.len(),
                if r.position_dependent {
                    ""
                } else {
                    " (the part does not change it: one search)"
                }
            );
        }
        eprintln!(
            "diagnostic_power: {}: searched in {:.0} s",
            f.as_str(),
            t.elapsed().as_secs_f64()
        );
        six.push(r);
    }
    eprintln!(
        "diagnostic_power: +6 dB severities in {:.0} s",
        t0.elapsed().as_secs_f64()
    );
    let own_severity = |f: &SixDbFamily, seed: u64| -> f64 {
        f.at(trial_position(&s, f.family, seed))
            .expect("every drawn part searched")[ref_k]
            .severity
    };

    if args.localise_only {
        return localise_only(&args, &s, &six, &own_severity, sigma_of(TARGET_SNR_DB));
    }

    // The trials: each run's ladder stands on its own part's +6 dB severity at the target SNR.
    let offsets = ladder(args.quick);
    let mut specs = Vec::new();
    let mut point_of = Vec::new();
    let mut points = Vec::new();
    for f in &six {
        for &snr in &args.snrs {
            for &off in &offsets {
                points.push(Point {
                    family: f.family,
                    snr_db: snr,
                    offset_db: off,
                    trials: Vec::new(),
                });
                for run in 0..args.runs {
                    let seed = 1000 + run as u64;
                    specs.push(TrialSpec {
                        family: f.family,
                        snr_db: snr,
                        sigma: sigma_of(snr),
                        severity: own_severity(f, seed) * 10f64.powf(off / 20.0),
                        seed,
                        // The localisation costs twice a trial: run where the targets are.
                        localise: args.localise && snr == TARGET_SNR_DB,
                    });
                    point_of.push(points.len() - 1);
                }
            }
        }
    }
    let t1 = Instant::now();
    let step = (specs.len() / 20).max(1);
    let trials = run_parallel(&specs, args.threads, &|sp| run_trial(&s, *sp), &|d, n| {
        if d % step == 0 || d == n {
            eprintln!(
                "diagnostic_power: trials {d}/{n} ({:.0} s)",
                t1.elapsed().as_secs_f64()
            );
        }
    });
    let trials_s = t1.elapsed().as_secs_f64();
    for (t, &k) in trials.into_iter().zip(&point_of) {
        points[k].trials.push(t.map_err(fail)?);
    }

    // The healthy runs: SNR 10 dB, runs of at most 500 blocks, one seed each.
    let t2 = Instant::now();
    let per_run = 500u64.min(healthy_blocks).max(1);
    let hruns: Vec<(u64, u64)> = (0..healthy_blocks.div_ceil(per_run))
        .map(|i| (5000 + i, per_run.min(healthy_blocks - i * per_run)))
        .collect();
    let healthy: Vec<HealthyRun> = run_parallel(
        &hruns,
        args.threads,
        &|&(seed, n)| run_healthy(&s, sigma_of(TARGET_SNR_DB), seed, n),
        &|d, n| {
            eprintln!(
                "diagnostic_power: healthy runs {d}/{n} ({:.0} s)",
                t2.elapsed().as_secs_f64()
            )
        },
    )
    .into_iter()
    .collect::<Result<_, _>>()
    .map_err(fail)?;
    let healthy_s = t2.elapsed().as_secs_f64();

    write_outputs(
        &args,
        &s,
        (&search_snrs, &six),
        &points,
        &healthy,
        (t0.elapsed().as_secs_f64(), trials_s, healthy_s),
    )
    .map_err(|e| (73, e))?;
    eprintln!(
        "diagnostic_power: done in {:.0} s; outputs in {}",
        t0.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}

/// `--localise-only`: the localisation of every family at SNR 10 dB on the ladder
/// (`--runs` parts and seeds per point, as the trials), and `--healthy-locations`
/// healthy runs per family (seeds 5000…) for its false alarms; `localisation.csv` and a
/// table on standard output.
fn localise_only(
    args: &Args,
    s: &PowerSettings,
    six: &[SixDbFamily],
    own_severity: &dyn Fn(&SixDbFamily, u64) -> f64,
    sigma: f64,
) -> Result<(), (u8, String)> {
    let mut specs = Vec::new();
    for f in six {
        for &off in &ladder(args.quick) {
            for run in 0..args.runs {
                let seed = 1000 + run as u64;
                specs.push((
                    off,
                    TrialSpec {
                        family: f.family,
                        snr_db: TARGET_SNR_DB,
                        sigma,
                        severity: own_severity(f, seed) * 10f64.powf(off / 20.0),
                        seed,
                        localise: true,
                    },
                ));
            }
        }
        for run in 0..args.healthy_locations {
            specs.push((
                f64::NAN,
                TrialSpec {
                    family: f.family,
                    snr_db: TARGET_SNR_DB,
                    sigma,
                    severity: 0.0,
                    seed: 5000 + run as u64,
                    localise: true,
                },
            ));
        }
    }
    let t = Instant::now();
    let step = (specs.len() / 20).max(1);
    let trials = run_parallel(
        &specs,
        args.threads,
        &|(_, sp)| run_localisation_trial(s, *sp),
        &|d, n| {
            if d % step == 0 || d == n {
                eprintln!(
                    "diagnostic_power: localisation trials {d}/{n} ({:.0} s)",
                    t.elapsed().as_secs_f64()
                );
            }
        },
    );
    let mut csv =
        String::from("family,offset_db,severity,seed,position,significant,located_index\n");
    let mut rows: Vec<(Family, f64, u64, u64, u64)> = Vec::new();
    for ((off, _), tr) in specs.iter().zip(trials) {
        let tr = tr.map_err(|e| (70, e))?;
        let (sig, idx) = tr.location.unwrap_or((false, 0));
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{sig},{idx}",
            tr.spec.family.as_str(),
            if off.is_nan() {
                "healthy".into()
            } else {
                format!("{off}")
            },
            tr.spec.severity,
            tr.spec.seed,
            tr.position,
        );
        let key = if off.is_nan() { f64::INFINITY } else { *off };
        let row = match rows
            .iter_mut()
            .find(|r| r.0 == tr.spec.family && r.1 == key)
        {
            Some(r) => r,
            None => {
                rows.push((tr.spec.family, key, 0, 0, 0));
                rows.last_mut().expect("pushed")
            }
        };
        row.2 += 1;
        row.3 += u64::from(sig);
        row.4 += u64::from(sig && tr.located_right() == Some(true));
    }
    std::fs::write(args.out.join("localisation.csv"), csv)
        .map_err(|e| (73, format!("{}: {e}", args.out.display())))?;
    println!("| family | re +6 dB | runs | significant | index right |");
    println!("|---|---|---|---|---|");
    for (f, off, n, sig, right) in rows {
        let off = if off.is_infinite() {
            "healthy".to_owned()
        } else {
            format!("{off:+.0} dB")
        };
        let right = if off == "healthy" {
            "–".to_owned()
        } else {
            format!("{:.2}", right as f64 / n as f64)
        };
        println!("| {} | {off} | {n} | {sig} | {right} |", f.as_str());
    }
    eprintln!(
        "diagnostic_power: localisation in {:.0} s; {}",
        t.elapsed().as_secs_f64(),
        args.out.join("localisation.csv").display()
    );
    Ok(())
}

fn write_outputs(
    args: &Args,
    s: &PowerSettings,
    (search_snrs, six): (&[f64], &[SixDbFamily]),
    points: &[Point],
    healthy: &[HealthyRun],
    times: (f64, f64, f64),
) -> Result<(), String> {
    let write = |name: &str, text: &str| {
        let p = args.out.join(name);
        std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))
    };
    // six_db.csv
    let mut csv =
        String::from("family,position,snr_db,healthy_noise_free,healthy,target,severity\n");
    for f in six {
        for (position, sx) in &f.positions {
            for (snr, x) in search_snrs.iter().zip(sx) {
                let _ = writeln!(
                    csv,
                    "{},{position},{snr},{:.6e},{:.6e},{:.6e},{:.6e}",
                    f.family.as_str(),
                    x.healthy_noise_free,
                    x.healthy,
                    x.target,
                    x.severity
                );
            }
        }
    }
    write("six_db.csv", &csv)?;
    // points.csv
    let mut csv = String::from(
        "family,snr_db,severity_min,severity_max,severity_db_re_6db,runs,detected,p_detect,p_detect_lo,p_detect_hi,\
         right_first_given_detected,right_named_given_detected,old_detected,p_old,\
         located_tested,located_right,mean_detect_block,mean_order_rise_db,alarms_before_onset\n",
    );
    for p in points {
        let d = p.count(Trial::detected);
        let (_, lo, hi) = rate(d, p.n());
        let (lt, lr) = p.located();
        let (smin, smax) = p.severities();
        let _ = writeln!(
            csv,
            "{},{},{smin:.6e},{smax:.6e},{},{},{d},{:.4},{:.4},{:.4},{},{},{},{:.4},{lt},{},{},{},{}",
            p.family.as_str(),
            p.snr_db,
            p.offset_db,
            p.n(),
            p.p_detect(),
            lo,
            hi,
            f3(p.right_first()),
            f3(p.right_named()),
            p.count(Trial::old_detected),
            p.p_old(),
            f3(lr),
            f2(p.mean_detect_block()),
            f2(p.mean_rise_db()),
            p.count(|t| t.alarm_before_onset),
        );
    }
    write("points.csv", &csv)?;
    // trials.csv
    let mut csv = String::from(
        "family,snr_db,severity,severity_db_re_6db,seed,position,detected_block,suspects,old_detected_block,\
         order_rise_db,located_significant,located_index,alarm_before_onset,\
         closest_indicator,closest_db,closest_blocks_over,comb_peak_db,comb_rise_db\n",
    );
    for p in points {
        for t in &p.trials {
            let _ = writeln!(
                csv,
                "{},{},{:.6e},{},{},{},{},{},{},{:.3},{},{},{},{},{:.2},{},{:.2},{:.2}",
                p.family.as_str(),
                p.snr_db,
                t.spec.severity,
                p.offset_db,
                t.spec.seed,
                t.position,
                t.detected_block.map_or(String::new(), |b| b.to_string()),
                t.suspects.join("+"),
                t.old_detected_block
                    .map_or(String::new(), |b| b.to_string()),
                t.order_rise_db,
                t.location.map_or(String::new(), |l| l.0.to_string()),
                t.location.map_or(String::new(), |l| l.1.to_string()),
                t.alarm_before_onset,
                t.closest_indicator,
                t.closest_db,
                t.closest_blocks_over,
                t.comb_peak_db,
                t.comb_rise_db,
            );
        }
    }
    write("trials.csv", &csv)?;
    // healthy.json
    let n: u64 = healthy.iter().map(|h| h.judged_blocks).sum();
    let k: u64 = healthy.iter().map(|h| h.alarm_blocks).sum();
    let alarms: u64 = healthy.iter().map(|h| h.alarms).sum();
    let old: u64 = healthy.iter().map(|h| h.old_alarms).sum();
    let (r, lo, hi) = rate(alarms, n);
    let (_, loo, hio) = rate(old, n);
    let closest_family = healthy
        .iter()
        .map(|h| h.closest_family_db)
        .fold(f64::NEG_INFINITY, f64::max);
    let closest_order = healthy
        .iter()
        .map(|h| h.closest_order_db)
        .fold(f64::NEG_INFINITY, f64::max);
    if !healthy.is_empty() {
        let mut components: Vec<String> = healthy
            .iter()
            .flat_map(|h| h.alarm_components.clone())
            .collect();
        components.sort();
        let ro = if n > 0 {
            old as f64 / n as f64
        } else {
            f64::NAN
        };
        let hj = serde_json::json!({
            "snr_db": TARGET_SNR_DB,
            "runs": healthy.len(),
            "judged_blocks": n,
            "false_alarms": alarms,
            "blocks_with_an_alarm_raised": k,
            "false_alarm_rate_per_block": r,
            "rate_95_lo": lo,
            "rate_95_hi": hi,
            "components": components,
            "old_per_order_false_alarms": old,
            "old_rate_per_block": ro,
            "old_rate_95_lo": loo,
            "old_rate_95_hi": hio,
            "closest_family_indicator_db_re_alert": closest_family,
            "closest_fault_order_indicator_db_re_alert": closest_order,
            "runs_detail": healthy.iter().map(|h| serde_json::json!({
                "seed": h.seed, "judged_blocks": h.judged_blocks, "false_alarms": h.alarms,
                "old_false_alarms": h.old_alarms, "closest_family_db": h.closest_family_db,
                "closest_order_db": h.closest_order_db,
            })).collect::<Vec<_>>(),
        });
        write(
            "healthy.json",
            &(serde_json::to_string_pretty(&hj).map_err(|e| e.to_string())? + "\n"),
        )?;
    }
    // table.md
    let mut md = String::new();
    let mut command = String::from("cargo run --release --example diagnostic_power --");
    if args.quick {
        command.push_str(" --quick");
    }
    let _ = write!(
        command,
        " --runs {} --snrs {}",
        args.runs,
        args.snrs
            .iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(",")
    );
    if healthy.is_empty() {
        command.push_str(" --healthy-blocks 0");
    }
    let _ = writeln!(
        md,
        "Written by `{command}` ({} runs per point, {} healthy blocks; {:.0} s in all: trials {:.0} s, \
         healthy runs {:.0} s, on {} threads). Every run's ladder stands on its own damaged part's \
         +6 dB severity at SNR {TARGET_SNR_DB} dB.\n",
        args.runs, n, times.0, times.1, times.2, args.threads
    );
    let met = |ok: bool| if ok { "met" } else { "**not met**" };
    let targets: Vec<&Point> = points
        .iter()
        .filter(|p| p.snr_db == TARGET_SNR_DB && p.offset_db == 0.0)
        .collect();
    if !targets.is_empty() {
        let _ = writeln!(
            md,
            "**Targets** (SNR 10 dB, each run at its own part's +6 dB severity; detection within {} blocks):\n",
            s.window_blocks
        );
        let _ = writeln!(
            md,
            "| family | +6 dB severity (over the parts) | P(detect) [95 % CI] | target ≥ 0.95 | right first | target ≥ 0.9 | right named | index right | target ≥ 0.9 | per-order P(detect) |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
        for p in &targets {
            let (_, lo, hi) = rate(p.count(Trial::detected), p.n());
            let (lt, lr) = p.located();
            let loc = if lt == 0 {
                ("not tested".to_string(), "—".to_string())
            } else {
                (f2(lr), met(lr >= 0.9).to_string())
            };
            let (smin, smax) = p.severities();
            let _ = writeln!(
                md,
                "| {} | {} | {:.2} [{:.2}, {:.2}] | {} | {} | {} | {} | {} | {} | {:.2} |",
                p.family.as_str(),
                range3(smin, smax),
                p.p_detect(),
                lo,
                hi,
                met(p.p_detect() >= 0.95),
                f2(p.right_first()),
                met(p.right_first() >= 0.9),
                f2(p.right_named()),
                loc.0,
                loc.1,
                p.p_old()
            );
        }
        let _ = writeln!(
            md,
            "\n**The runs not detected at the target point** (rise: the family's own order in the last \
             block over its warm-up level; closest: the family indicator nearest its alert limit in the \
             window, its peak over alert and its longest run of blocks over it — an alarm needs {}; own comb: \
             the family's comb, its peak re alert and its last block's rise over the warm-up):\n",
            s.alarms.on_delay_blocks
        );
        let _ = writeln!(
            md,
            "| family | seed | part | severity | rise [dB] | closest | peak re alert [dB] | blocks over in a row | own comb peak re alert [dB] | own comb rise [dB] | per-order detected |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|");
        let mut none = true;
        for p in &targets {
            for t in p.trials.iter().filter(|t| !t.detected()) {
                none = false;
                let _ = writeln!(
                    md,
                    "| {} | {} | {} | {:.3} | {:.2} | {} | {:.2} | {} | {:.2} | {:.2} | {} |",
                    p.family.as_str(),
                    t.spec.seed,
                    t.position,
                    t.spec.severity,
                    t.order_rise_db,
                    if t.closest_indicator.is_empty() {
                        "—"
                    } else {
                        &t.closest_indicator
                    },
                    t.closest_db,
                    t.closest_blocks_over,
                    t.comb_peak_db,
                    t.comb_rise_db,
                    if t.old_detected() { "yes" } else { "no" }
                );
            }
        }
        if none {
            let _ = writeln!(md, "| (none) | | | | | | | | | | |");
        }
        let _ = writeln!(md);
    }
    if healthy.is_empty() {
        let _ = writeln!(
            md,
            "**False alarms**: no healthy runs in this run (`--healthy-blocks 0`).\n"
        );
    } else {
        let _ = writeln!(
            md,
            "**False alarms** (healthy, SNR 10 dB): {alarms} component alarms in {n} judged blocks, \
             {:.2e} per block [95 % CI {:.2e}, {:.2e}] (target: none in 10 000: {}); the old per-order \
             rule (the three fault orders): {old} [{:.2e}, {:.2e}]. Closest approach to an alert limit: \
             family indicators {:.2} dB, fault-order indicators {:.2} dB.\n",
            r,
            lo,
            hi,
            met(alarms == 0 && n >= 10_000),
            loo,
            hio,
            closest_family,
            closest_order
        );
    }
    let _ = writeln!(
        md,
        "**Smallest severity detected** (the lowest ladder step with P(detect) ≥ 0.95 within {} blocks, \
         in dB re each run's own +6 dB severity at SNR 10 dB, and its severities over the parts; — none):\n",
        s.window_blocks
    );
    let _ = writeln!(
        md,
        "| family | SNR [dB] | +6 dB severity at this SNR (over the parts) | component alarms | per-order alarm |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|");
    for f in six {
        for &snr in &args.snrs {
            let k = search_snrs
                .iter()
                .position(|&x| x == snr)
                .expect("searched");
            let here: Vec<&Point> = points
                .iter()
                .filter(|p| p.family == f.family && p.snr_db == snr)
                .collect();
            let smallest = |g: &dyn Fn(&Point) -> f64| {
                here.iter()
                    .filter(|p| g(p) >= 0.95)
                    .min_by(|a, b| a.offset_db.total_cmp(&b.offset_db))
                    .map_or_else(
                        || "—".to_string(),
                        |p| {
                            let (lo, hi) = p.severities();
                            format!("{:+} dB: {}", p.offset_db, range3(lo, hi))
                        },
                    )
            };
            let (lo, hi) = f.range(k);
            let _ = writeln!(
                md,
                "| {} | {snr} | {} | {} | {} |",
                f.family.as_str(),
                range3(lo, hi),
                smallest(&|p| p.p_detect()),
                smallest(&|p| p.p_old())
            );
        }
    }
    let _ = writeln!(
        md,
        "\n**Every point** (right first / named: among the detected runs; index right: among the runs the localisation tested; rise: the family's own order in the last block over its healthy warm-up level):\n"
    );
    let _ = writeln!(
        md,
        "| family | SNR [dB] | severity (over the parts) | re +6 dB [dB] | P(detect) | per-order P(detect) | mean block | right first | right named | index right | rise [dB] |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|");
    for p in points {
        let (lt, lr) = p.located();
        let (smin, smax) = p.severities();
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:+} | {:.2} | {:.2} | {} | {} | {} | {} | {} |",
            p.family.as_str(),
            p.snr_db,
            range3(smin, smax),
            p.offset_db,
            p.p_detect(),
            p.p_old(),
            f2(p.mean_detect_block()),
            f2(p.right_first()),
            f2(p.right_named()),
            if lt == 0 { "—".into() } else { f2(lr) },
            f2(p.mean_rise_db())
        );
    }
    write("table.md", &md)?;
    // Plots: one panel per family, a line per SNR (component alarms) and per SNR (per-order).
    let panel = |f: Family, y_label: &str, what: &dyn Fn(&Point) -> Vec<(String, f64)>| {
        let mut c = Chart::new(
            format!(
                "{} (each run's own +6 dB severity at SNR 10 dB = 0 dB)",
                f.as_str()
            ),
            "severity re the run's own +6 dB severity at SNR 10 dB [dB]",
            y_label,
        );
        let ps: Vec<&Point> = points.iter().filter(|p| p.family == f).collect();
        let mut labels: Vec<String> = Vec::new();
        for p in &ps {
            for (l, _) in what(p) {
                if !labels.contains(&l) {
                    labels.push(l);
                }
            }
        }
        for l in labels {
            let (x, y): (Vec<f64>, Vec<f64>) = ps
                .iter()
                .filter_map(|p| {
                    what(p)
                        .into_iter()
                        .find(|(m, _)| *m == l)
                        .map(|(_, v)| (p.offset_db, v))
                })
                .filter(|(_, v)| v.is_finite())
                .unzip();
            if !x.is_empty() {
                c = c.series(l, x, y, SeriesStyle::LinePoints);
            }
        }
        c
    };
    let fams: Vec<Family> = six.iter().map(|f| f.family).collect();
    let detection: Vec<Chart> = fams
        .iter()
        .map(|&f| {
            panel(f, "P(detected within 10 blocks)", &|p| {
                vec![
                    (
                        format!("component alarm, SNR {} dB", p.snr_db),
                        p.p_detect(),
                    ),
                    (format!("per-order alarm, SNR {} dB", p.snr_db), p.p_old()),
                ]
            })
        })
        .collect();
    // One figure: its panels, one per family, under a title naming the runs.
    let figure = |file: &str, what: &str, charts: &[Chart]| {
        let title = format!(
            "{what}, FCA 25 at {MEAN_HZ} Hz ± {} %, {} runs per point",
            args.speed_depth * 100.0,
            args.runs
        );
        let size = (1200, 450 * fams.len() as u32);
        write_panels(&args.out.join(file), &title, charts, size).map_err(|e| e.to_string())
    };
    figure(
        "diagnostic-power-detection.png",
        "Detection probability",
        &detection,
    )?;
    let suspect: Vec<Chart> = fams
        .iter()
        .map(|&f| {
            panel(f, "rate", &|p| {
                let mut v = vec![(
                    format!("right first suspect (of detected), SNR {} dB", p.snr_db),
                    p.right_first(),
                )];
                let (lt, lr) = p.located();
                if lt > 0 {
                    v.push((
                        format!("index right (localisation), SNR {} dB", p.snr_db),
                        lr,
                    ));
                }
                v
            })
        })
        .collect();
    figure(
        "diagnostic-power-suspect.png",
        "Right suspect and located part",
        &suspect,
    )
}
