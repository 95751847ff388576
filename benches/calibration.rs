//! Time to calibrate one operating-point bin: the healthy model (Table 2 drive,
//! f_s = 20 kHz, 4 Hz, 10 N·m, noise-free) streamed through the shared dsp chain
//! at the daemon's default analysis (K = 512, R = 64, overlap 0.5, Hann, ±2 bins),
//! two blocks averaged after a 3-time-constant warm-up; and the same bin for a block
//! whose speed swings ±20 % every 8 s, the model along that block's speed trace.
//!
//! And the statistics of `cyclomon calibrate` (and of the daemon's commissioning, which
//! calls the same builder): `calibration_file::build` on 3 runs × 2000 healthy blocks of
//! 9 indicators over 4 speed bins (log-normal fits, lag-1 correlation, Student-t
//! prediction bounds at p = 1e-5 and 1e-7), with the model's baselines given (a constant),
//! so the figure is the statistics alone.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::OrderOptions;
use cyclomon::dsp::analysis::ChainSettings;
use cyclomon::dsp::spectrum::Averaging;
use cyclomon::dsp::tracker::TrackerSettings;
use cyclomon::dsp::window::WindowKind;
use cyclomon::model::profile::MotionProfile;
use cyclomon::model::simulator::SimConfig;
use cyclomon::monitor::calibration_file::{
    self, AnalysisInfo, BuildInput, HealthyBlock, ModelInfo, SourceInfo, TorqueCoverage,
};
use cyclomon::monitor::{
    BaselineSource, BinSpec, Factor, ModelBaseline, ModelRun, OperatingPoint, SpeedTrace,
    ThresholdFactors,
};
use std::sync::Arc;

fn bench(c: &mut Criterion) {
    let drive = DriveGeometry::fca25g29();
    let orders = drive.characteristic_orders(&OrderOptions::default());
    let chain = ChainSettings {
        tracker: TrackerSettings::new(2e4, 512, 64).with_overlap(0.5),
        window: WindowKind::Hann,
        averaging: Averaging::Linear,
        band_bins: 2,
        envelope: None,
    };
    let src = ModelBaseline::new(
        drive,
        SimConfig {
            snr_db: None,
            ..SimConfig::table2()
        },
        chain,
        orders,
    );
    let p = OperatingPoint::new(4.0, 10.0);
    c.bench_function("model_baseline_one_bin_4hz_k512_r64", |b| {
        b.iter(|| black_box(src.baseline(black_box(&p)).map(|v| v.len())))
    });
    // The same bin for a block whose speed swings ±20 % every 8 s: the model along the
    // block's trace (one knot per revolution, 64 revolutions), played back and forth.
    let sine = MotionProfile::Sine {
        mean_hz: 4.0,
        amplitude_hz: 0.8,
        frequency_hz: 1.0 / 8.0,
    };
    let mut knots = Vec::new();
    let (mut t, mut turns) = (0.0, 0.0);
    while turns < 64.0 {
        knots.push((t, sine.speed_hz(t)));
        // Next revolution at the local speed (the bench needs a realistic trace, not an
        // exact one).
        let dt = 1.0 / sine.speed_hz(t);
        t += dt;
        turns += 1.0;
    }
    let run = ModelRun {
        speed_hz: 4.0,
        torque_nm: 10.0,
        swing_percent: 20,
        trace: Some(Arc::new(SpeedTrace::new(knots).expect("trace"))),
    };
    c.bench_function("model_baseline_one_bin_4hz_swing20_k512_r64", |b| {
        b.iter(|| black_box(src.baseline_along(black_box(&run)).map(|v| v.len())))
    });
    let input = statistics_input();
    let model = |_: &OperatingPoint| Ok(vec![1e-3; 9]);
    c.bench_function(
        "calibrate_statistics_3x2000_blocks_9_indicators_4_bins",
        |b| {
            b.iter(|| {
                black_box(
                    calibration_file::build(black_box(input.clone()), &model).map(|f| f.bin.len()),
                )
            })
        },
    );
}

/// 3 runs of 2000 blocks, 9 indicators, speeds cycling over 4 bins (2, 4, 6, 8 Hz), the
/// values log-normal-like from a fixed pseudo-random sequence (AR(1), ρ = 0.5).
fn statistics_input() -> BuildInput {
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut uniform = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    let names: Vec<String> = (0..9).map(|k| format!("i{k}")).collect();
    let runs = (0..3)
        .map(|r| {
            let mut y = vec![0.0f64; 9];
            let blocks: Vec<HealthyBlock> = (0..2000)
                .map(|k| {
                    for v in &mut y {
                        *v = 0.5 * *v + (uniform() - 0.5);
                    }
                    HealthyBlock {
                        point: OperatingPoint::new(2.0 * (1 + (k / 500) % 4) as f64, 20.0),
                        values: y.iter().map(|v| (-3.0 + 0.2 * v).exp()).collect(),
                    }
                })
                .collect();
            let source = SourceInfo {
                name: format!("h{r}"),
                samples: 0,
                duration_s: 1.0,
                sha256: calibration_file::sha256_hex(&[r as u8]),
                blocks: 2000,
            };
            (source, blocks)
        })
        .collect();
    BuildInput {
        machine: "m1".into(),
        drive: DriveGeometry::fca25g29(),
        created: "2026-12-20T00:00:00Z".into(),
        torque: TorqueCoverage::Binned,
        bins: BinSpec::default(),
        analysis: AnalysisInfo {
            samples_per_rev: 512,
            revs_per_block: 87,
            overlap: 0.5,
            window: "hann".into(),
            band_bins: 1,
            average_alpha: 0.5,
        },
        indicators: names,
        pfa: 1e-4,
        factors: ThresholdFactors::new(
            Factor::Ratio(10f64.powf(0.15)),
            Factor::Ratio(10f64.powf(0.6)),
        )
        .expect("factors"),
        baseline_floor_ratio: 1e-3,
        model: ModelInfo {
            fn_hz: 140.0,
            zeta: 5e-4,
            stiffness_n_per_m: 2e13,
            scale: 1.0,
            sdof_source: "configured".into(),
            nominal_torque_nm: None,
        },
        runs,
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
