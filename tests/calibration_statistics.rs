//! Issue 10 items 2 and 6: limits from healthy recordings meet their false-alarm target
//! on healthy runs the calibration did not see, and a fault 6 dB over the healthy level
//! at its order is still detected.
//!
//! The simulator (Table 2 drive at 8 Hz, SNR 10 dB) feeds the daemon's pipeline directly
//! (no files). Three healthy runs (seeds 1–3) make the calibration at `--pfa 1e-2`, so
//! that a few hundred unseen blocks measure the rate meaningfully; three other seeds are
//! judged. The rate is per block and per machine (any indicator over its alert), with a
//! 95 % Clopper–Pearson interval whose lower end must not exceed the target. Blocks
//! overlap and are exponentially averaged, so they are not independent: the interval is
//! narrower than the truth, which makes the check stricter, not looser.

use cyclomon::drive::orders::FaultKind;
use cyclomon::io::recording::{AccelChannel, Recording};
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::{FaultSpec, SimConfig, Simulator};
use cyclomon::monitor::calibration_file::{
    self, AnalysisInfo, BuildInput, CalibrationFile, HealthyBlock, ModelInfo, SourceInfo,
    TorqueCoverage,
};
use cyclomon::monitor::healthy_stats::clopper_pearson;
use cyclomon::monitor::{BaselineSource, LimitSource, OperatingPoint};
use cyclomon::pipeline::offline::run_recording;
use cyclomon::pipeline::{
    AngleSource, BlockRecord, MachinePipeline, PipelineSettings, TorqueSource,
};
use cyclomon::service::config::Settings;

const FS: f64 = 10_240.0;
const SPEED: f64 = 8.0;
const TORQUE: f64 = 9.0;
const SNR_DB: f64 = 10.0;
const R: usize = 16;
const PFA: f64 = 1e-2;

fn settings() -> PipelineSettings {
    let s = Settings::defaults().expect("defaults");
    let mut m = s.machines[0].clone();
    m.accel_channels = vec!["accel".into()];
    m.angle_source = AngleSource::Encoder;
    m.torque = TorqueSource::Fixed { nm: TORQUE };
    m.speed_min_hz = 1.0;
    let mut a = s.analysis.clone();
    a.revs_per_block = R;
    let mut ps = PipelineSettings::new(&a, &s.thresholds, &s.alarms, &m).expect("settings");
    ps.keep_spectra = false;
    ps
}

fn sim(seed: u64, faults: Vec<FaultSpec>, sigma: Option<f64>, snr: Option<f64>) -> Simulator {
    let cfg = SimConfig {
        fs_hz: FS,
        samples: (20.0 * FS) as u64,
        profile: MotionProfile::Constant { speed_hz: SPEED },
        torque_nm: TORQUE,
        faults,
        snr_db: snr,
        seed,
        ..SimConfig::table2()
    };
    // A drive that has been running (the daemon joins a running machine): started at
    // rest, the table-2 resonance (ζ = 5e-4, τ = 2.3 s) rings freely at order 17.5 for
    // the first ~10 s, between the lines, where the lobe/roller combs read it.
    let mut s =
        Simulator::new_running(&cyclomon::drive::DriveGeometry::fca25g29(), &cfg).expect("sim");
    if let Some(sig) = sigma {
        s.set_noise_sigma(sig);
    }
    s
}

/// `seconds` of a simulator through the pipeline: the judged blocks.
fn blocks(mut s: Simulator, seconds: f64, gain: f64) -> Vec<BlockRecord> {
    let n = (seconds * FS) as usize;
    let (mut x, mut a) = (vec![0.0; n], vec![0.0; n]);
    s.next_batch(n, &mut x, &mut a);
    for v in &mut x {
        *v *= gain;
    }
    let rec = Recording {
        sample_rate_hz: FS,
        start_s: 0.0,
        accel: vec![AccelChannel {
            name: "accel".into(),
            values: x,
        }],
        angle_rad: Some(a),
        tacho_v: None,
        torque_nm: None,
    };
    let mut p = MachinePipeline::new(settings()).expect("pipeline");
    run_recording(&mut p, rec, None, false, "accel", false, &mut |_| {}).expect("run")
}

fn healthy(b: &[BlockRecord]) -> Vec<HealthyBlock> {
    b.iter()
        .filter(|b| b.quality.is_none())
        .map(|b| HealthyBlock {
            point: OperatingPoint::new(b.speed_hz, b.torque_nm),
            values: b.indicators.iter().map(|i| i.value).collect(),
        })
        .collect()
}

fn calibrate(runs: Vec<Vec<BlockRecord>>) -> CalibrationFile {
    let ps = settings();
    let names: Vec<String> = ps.orders.iter().map(|o| o.name.clone()).collect();
    let baseline = ps.baseline(FS);
    let model = |c: &OperatingPoint| {
        let v = baseline.baseline(c)?;
        Ok(names
            .iter()
            .map(|n| v.iter().find(|(m, _)| m == n).map_or(0.0, |(_, x)| *x))
            .collect())
    };
    let input = BuildInput {
        machine: "m1".into(),
        drive: ps.machine.drive.clone(),
        created: "2026-12-18T00:00:00Z".into(),
        torque: TorqueCoverage::Binned,
        bins: ps.cache.bins,
        analysis: AnalysisInfo {
            samples_per_rev: ps.samples_per_rev,
            revs_per_block: ps.revs_per_block,
            overlap: ps.overlap,
            window: ps.window.as_str().into(),
            band_bins: ps.band_bins,
            average_alpha: 0.5,
        },
        indicators: names.clone(),
        pfa: PFA,
        factors: ps.cache.factors,
        baseline_floor_ratio: ps.cache.baseline_floor_ratio,
        model: ModelInfo {
            fn_hz: ps.model.sdof.natural_hz,
            zeta: ps.model.sdof.damping_ratio,
            stiffness_n_per_m: ps.model.sdof.stiffness_n_per_m,
            scale: 1.0,
            sdof_source: "configured".into(),
            nominal_torque_nm: None,
        },
        runs: runs
            .iter()
            .enumerate()
            .map(|(i, b)| {
                (
                    SourceInfo {
                        name: format!("h{i}"),
                        samples: 0,
                        duration_s: 0.0,
                        sha256: calibration_file::sha256_hex(&[i as u8]),
                        blocks: b.len() as u64,
                    },
                    healthy(b),
                )
            })
            .collect(),
    };
    calibration_file::build(input, &model).expect("calibration")
}

/// Per block: the indicators over their alert (judged against the file's bin).
fn over_alert(file: &CalibrationFile, b: &BlockRecord) -> Vec<String> {
    let point = OperatingPoint::new(b.speed_hz, b.torque_nm);
    let key = file.bin_of(&point).expect("a bin");
    let cal = file.calibration(&key, "cal.toml").expect("covered");
    b.indicators
        .iter()
        .filter(|i| {
            cal.thresholds_for(&i.name)
                .is_some_and(|t| i.value > t.alert)
        })
        .map(|i| i.name.clone())
        .collect()
}

/// The severity of a housing-pin fault that lifts its band power by `rise_db` over the
/// noisy healthy level: band power is quadratic in the severity (noise-free runs at 0,
/// 1 and 2 give its coefficients), and the noise adds its own power.
fn severity_for_rise(rise_db: f64, k: usize, healthy_noisy: f64) -> f64 {
    let fault = |s: f64| FaultSpec {
        kind: FaultKind::HousingPin,
        discs: 1,
        severity: s,
        onset_s: 0.0,
        position: 1,
    };
    let power = |s: f64| {
        let f = if s > 0.0 { vec![fault(s)] } else { vec![] };
        let b = blocks(sim(1, f, None, None), 30.0, 1.0);
        let v: Vec<f64> = b
            .iter()
            .skip(4)
            .map(|b| b.indicators[k].value.powi(2))
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let (p0, p1, p2) = (power(0.0), power(1.0), power(2.0));
    let c = (p2 - 2.0 * p1 + p0) / 2.0;
    let b = p1 - p0 - c;
    let rhs = 10f64.powf(rise_db / 10.0) * healthy_noisy - healthy_noisy;
    let s = (-b + (b * b + 4.0 * c * rhs).sqrt()) / (2.0 * c);
    assert!(s.is_finite() && s > 0.0, "severity {s}");
    s
}

#[test]
fn limits_from_healthy_runs_meet_the_false_alarm_target_on_unseen_runs() {
    let sigma = sim(1, vec![], None, Some(SNR_DB)).noise_sigma();
    let seen: Vec<Vec<BlockRecord>> = (1..=3)
        .map(|seed| blocks(sim(seed, vec![], Some(sigma), Some(SNR_DB)), 200.0, 1.0))
        .collect();
    let file = calibrate(seen);
    assert_eq!(
        file.bin.len(),
        1,
        "{:?}",
        file.bin.iter().map(|b| &b.label).collect::<Vec<_>>()
    );
    let bin = &file.bin[0];
    assert!(
        bin.indicator.iter().all(|i| i.source == LimitSource::Data),
        "every indicator has enough healthy blocks"
    );
    // The file as written reads back the same.
    let back = CalibrationFile::parse(&file.to_toml(), "cal.toml").expect("round trip");
    assert_eq!(back, file);

    // Unseen healthy runs: the per-block false-alarm rate.
    let (mut n, mut k) = (0u64, 0u64);
    for seed in 11..=13 {
        for b in blocks(sim(seed, vec![], Some(sigma), Some(SNR_DB)), 200.0, 1.0)
            .iter()
            .filter(|b| b.quality.is_none())
        {
            n += 1;
            if !over_alert(&file, b).is_empty() {
                k += 1;
            }
        }
    }
    let (lo, hi) = clopper_pearson(k, n, 0.05);
    eprintln!(
        "false alarms: {k} of {n} unseen healthy blocks = {:.4} (95 % CI {lo:.4}–{hi:.4}), target {PFA}",
        k as f64 / n as f64
    );
    assert!(n >= 500, "{n} blocks");
    assert!(lo <= PFA, "measured rate {k}/{n} is above the target {PFA}");

    // A housing-pin fault 6 dB over the healthy level at its order is detected.
    let ps = settings();
    let j = ps
        .orders
        .iter()
        .position(|o| o.name == "housing_pin")
        .expect("housing_pin");
    let healthy_power = bin.indicator[j].median.powi(2);
    let s = severity_for_rise(6.0, j, healthy_power);
    let fault = vec![FaultSpec {
        kind: FaultKind::HousingPin,
        discs: 1,
        severity: s,
        onset_s: 0.0,
        position: 1,
    }];
    let faulty = blocks(sim(21, fault, Some(sigma), Some(SNR_DB)), 60.0, 1.0);
    let judged: Vec<&BlockRecord> = faulty.iter().skip(4).collect();
    let hit = judged
        .iter()
        .filter(|b| over_alert(&file, b).iter().any(|n| n == "housing_pin"))
        .count();
    eprintln!(
        "housing pin at +6 dB (severity {s:.3}): {hit} of {} blocks over alert",
        judged.len()
    );
    assert!(
        hit * 10 >= judged.len() * 9,
        "{hit} of {} blocks over alert",
        judged.len()
    );
}
