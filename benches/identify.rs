//! Speed of SDOF identification (issue 10, item 1): `cyclomon identify`'s compute on
//! the stated case, 20 s at 20 kHz (n = 4e5), a varying speed (4 ± 1.5 Hz at
//! 0.37 Hz), SNR 0 dB. Goal: well under a second.
//!
//! `cargo bench --bench identify -- --warm-up-time 1 --measurement-time 5`
//!
//! * `identify/skeleton`: the model's skeleton from the recorded angle.
//! * `identify/fit_217Hz_z5e-3`, `identify/fit_2000Hz_z2e-2`: plan + identify
//!   (FFTs, locator, grids, LM, statistics), without the file reading.
//! * `identify/end_to_end_217Hz`: skeleton + plan + identify.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use cyclomon::drive::DriveGeometry;
use cyclomon::model::identify::{Identifier, Torque, healthy_skeleton};
use cyclomon::model::{KernelSign, MotionProfile, Sdof, SimConfig, simulate};

fn record(fn_hz: f64, zeta: f64) -> (Vec<f64>, Vec<f64>) {
    let cfg = SimConfig {
        samples: 400_000,
        profile: MotionProfile::Sine {
            mean_hz: 4.0,
            amplitude_hz: 1.5,
            frequency_hz: 0.37,
        },
        sdof: Sdof {
            natural_hz: fn_hz,
            damping_ratio: zeta,
            stiffness_n_per_m: 2e13,
            sign: KernelSign::Corrected,
        },
        snr_db: Some(0.0),
        seed: 3,
        ..SimConfig::table2()
    };
    let sim = simulate(&DriveGeometry::fca25g29(), &cfg).expect("a valid configuration");
    (sim.accel, sim.angle_rad)
}

fn identify(c: &mut Criterion) {
    let d = DriveGeometry::fca25g29();
    let mut g = c.benchmark_group("identify");
    g.sample_size(20);
    let (accel, angle) = record(217.3, 5e-3);
    g.bench_function("skeleton", |b| {
        b.iter(|| healthy_skeleton(&d, black_box(&angle), Torque::Constant(9.0)))
    });
    let (x, events) = healthy_skeleton(&d, &angle, Torque::Constant(9.0));
    g.bench_function("fit_217Hz_z5e-3", |b| {
        b.iter(|| {
            let mut id = Identifier::new(x.len(), 2e4).expect("long enough");
            let r = id.identify(black_box(&x), black_box(&accel), events);
            assert!(r.expect("good data").identifiable);
        })
    });
    g.bench_function("end_to_end_217Hz", |b| {
        b.iter(|| {
            let (x, events) = healthy_skeleton(&d, black_box(&angle), Torque::Constant(9.0));
            let mut id = Identifier::new(x.len(), 2e4).expect("long enough");
            id.identify(&x, black_box(&accel), events)
                .expect("good data")
        })
    });
    let (accel2, angle2) = record(2000.0, 2e-2);
    let (x2, events2) = healthy_skeleton(&d, &angle2, Torque::Constant(9.0));
    g.bench_function("fit_2000Hz_z2e-2", |b| {
        b.iter(|| {
            let mut id = Identifier::new(x2.len(), 2e4).expect("long enough");
            let r = id.identify(black_box(&x2), black_box(&accel2), events2);
            assert!(r.expect("good data").identifiable);
        })
    });
    g.finish();
}

criterion_group!(benches, identify);
criterion_main!(benches);
