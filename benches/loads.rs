//! Speed of the internal loads and of the efficiency integral.
//!
//! `cargo bench --bench loads -- --warm-up-time 1 --measurement-time 3`

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::efficiency::{DEFAULT_STEPS, EfficiencyParams, efficiency};
use cyclomon::drive::loads::{LoadForm, disc_loads, drive_loads};

fn bench(c: &mut Criterion) {
    let g = DriveGeometry::fca25g29();
    c.bench_function("disc_loads (60 pins, 12 rollers)", |b| {
        b.iter(|| disc_loads(&g, black_box(9.0), black_box(0.3), 1, LoadForm::Corrected))
    });
    c.bench_function("drive_loads (3 discs)", |b| {
        b.iter(|| drive_loads(&g, black_box(9.0), black_box(0.3), LoadForm::Corrected))
    });
    let p = EfficiencyParams::default();
    c.bench_function("efficiency (3600 crank angles)", |b| {
        b.iter(|| efficiency(&g, black_box(&p), LoadForm::Corrected, DEFAULT_STEPS))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
