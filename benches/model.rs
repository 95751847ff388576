//! Speed of the signal model (issue 2, item 8).
//!
//! `cargo bench --bench model -- --warm-up-time 1 --measurement-time 3`
//!
//! * `table2/*`: the paper's Table 2 case (n = n_s = 4e5), one-shot, noise-free and with
//!   0 dB noise, by the recursion and by FFT overlap-add (plan included). Goal ≤ 10 ms.
//! * `recursion`: the bare recursion over a skeleton, in samples/s. Goal ≥ 100 M/s.
//! * `overlap_add`: the planned FFT convolution alone (n = n_s = 4e5).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;

use cyclomon::drive::DriveGeometry;
use cyclomon::model::convolve::OverlapAdd;
use cyclomon::model::simulator::recursive_filter;
use cyclomon::model::{Engine, SimConfig, Simulator, simulate};
use rustfft::num_complex::Complex64;

fn table2(c: &mut Criterion) {
    let d = DriveGeometry::fca25g29();
    let clean = SimConfig {
        snr_db: None,
        ..SimConfig::table2()
    };
    let mut g = c.benchmark_group("table2");
    g.throughput(Throughput::Elements(400_000));
    g.bench_function("recursion_clean", |b| {
        b.iter(|| simulate(&d, black_box(&clean)).unwrap())
    });
    g.bench_function("recursion_snr0", |b| {
        b.iter(|| simulate(&d, black_box(&SimConfig::table2())).unwrap())
    });
    let fft = SimConfig {
        engine: Engine::Fft,
        ..clean.clone()
    };
    g.bench_function("fft_clean", |b| {
        b.iter(|| simulate(&d, black_box(&fft)).unwrap())
    });
    g.finish();
}

fn kernels(c: &mut Criterion) {
    let d = DriveGeometry::fca25g29();
    let cfg = SimConfig {
        snr_db: None,
        ..SimConfig::table2()
    };
    let n = 400_000;
    let mut x = vec![0.0; n];
    let mut a = vec![0.0; n];
    Simulator::new(&d, &cfg)
        .unwrap()
        .next_skeleton(n, &mut x, &mut a);
    let mut y = vec![0.0; n];
    let mut g = c.benchmark_group("kernels");
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("recursion", |b| {
        b.iter(|| {
            let mut z = Complex64::new(0.0, 0.0);
            recursive_filter(&cfg.sdof, cfg.fs_hz, black_box(&x), &mut y, &mut z);
            black_box(z)
        })
    });
    let kernel = cfg.sdof.samples(cfg.fs_hz, n);
    let mut ola = OverlapAdd::new(&kernel, n);
    g.bench_function("overlap_add", |b| {
        b.iter(|| ola.process(black_box(&x), &mut y))
    });
    let mut st = Simulator::new(&d, &cfg).unwrap();
    let mut acc = vec![0.0; 4096];
    let mut ang = vec![0.0; 4096];
    g.throughput(Throughput::Elements(4096));
    g.bench_function("stream_batch_4096", |b| {
        b.iter(|| st.next_batch(4096, &mut acc, &mut ang))
    });
    g.finish();
}

criterion_group!(benches, table2, kernels);
criterion_main!(benches);
