//! The monitor's per-block cost: the quality checks on one block of raw samples
//! and the alarm judgement of one block of indicator values.
//!
//! `cargo bench --bench monitor -- --warm-up-time 1 --measurement-time 3`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use cyclomon::drive::DriveGeometry;
use cyclomon::drive::orders::OrderOptions;
use cyclomon::monitor::quality::{QualityConfig, check_block};
use cyclomon::monitor::{
    AlarmConfig, BaselineSource, BlockInput, CacheConfig, CalibrationError, MachineMonitor,
    OperatingPoint, QualityVerdict,
};
use std::hint::black_box;

struct Flat(Vec<String>);

impl BaselineSource for Flat {
    fn baseline(&self, _: &OperatingPoint) -> Result<Vec<(String, f64)>, CalibrationError> {
        Ok(self.0.iter().map(|n| (n.clone(), 0.5)).collect())
    }
}

fn quality(c: &mut Criterion) {
    // One second of one channel at 25.6 kHz, the shaft at 4 Hz.
    let n = 25_600;
    let accel: Vec<f32> = (0..n).map(|k| (k as f32 * 0.37).sin() * 2.0).collect();
    let angles: Vec<f64> = (0..n)
        .map(|k| (k as f64 * std::f64::consts::TAU * 4.0 / 25_600.0) % std::f64::consts::TAU)
        .collect();
    let cfg = QualityConfig {
        full_scale: Some(10.0),
        ..QualityConfig::default()
    };
    let mut g = c.benchmark_group("quality");
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("check_block_25600_f32_with_encoder", |b| {
        b.iter(|| check_block(black_box(&accel), Some(black_box(&angles)), &cfg))
    });
    g.finish();
}

fn judge(c: &mut Criterion) {
    let orders = DriveGeometry::fca25g29().characteristic_orders(&OrderOptions::default());
    let names: Vec<String> = orders.iter().map(|o| o.name.clone()).collect();
    let mut m = MachineMonitor::new(
        "m1",
        &orders,
        AlarmConfig::default(),
        CacheConfig::new("fca25g29", vec![]),
    )
    .unwrap();
    let p = OperatingPoint::new(4.0, 10.0);
    let values = vec![0.6; orders.len()];
    let mut k = 0i64;
    let mut block = |m: &mut MachineMonitor, out: &mut Vec<_>| {
        k += 1;
        let b = BlockInput {
            block_start_ns: k,
            block_end_ns: k,
            time_ns: k,
            point: p,
            quality: QualityVerdict::Good,
            values: &values,
            noise_floor: &[],
        };
        m.process_block(&b, out)
    };
    let mut out = Vec::new();
    let job = block(&mut m, &mut out).unwrap();
    m.complete(job.run(&Flat(names))).unwrap();
    c.bench_function("machine_process_block_9_indicators", |b| {
        b.iter(|| {
            out.clear();
            block(&mut m, &mut out);
            black_box(out.len())
        })
    });
}

criterion_group!(benches, quality, judge);
criterion_main!(benches);
