//! Time to calibrate one operating-point bin: the healthy model (Table 2 drive,
//! f_s = 20 kHz, 4 Hz, 10 N·m, noise-free) streamed through the shared dsp chain
//! at the daemon's default analysis (K = 512, R = 64, overlap 0.5, Hann, ±2 bins),
//! two blocks averaged after a 3-time-constant warm-up.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::OrderOptions;
use cyclomon::dsp::analysis::ChainSettings;
use cyclomon::dsp::spectrum::Averaging;
use cyclomon::dsp::tracker::TrackerSettings;
use cyclomon::dsp::window::WindowKind;
use cyclomon::model::simulator::SimConfig;
use cyclomon::monitor::{BaselineSource, ModelBaseline, OperatingPoint};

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
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
