//! Cost of reading a CSV recording: the number parser alone (`io::read::parse_number`,
//! fast-float2, against the standard library's and the hand-written parser cyclomon had
//! before), and the whole CSV parse of an in-memory record (header, cells, columns, time
//! check), as `cyclomon analyze` pays it for the 60 s, 20 kHz record of docs/operations.md.
//!
//! `cargo bench --bench csv -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use cyclomon::io::read::{parse_csv, parse_number, reference_parse_number};
use cyclomon::io::recording::Recording;
use cyclomon::io::write::write_csv_to;
use cyclomon::model::simulator::{SimConfig, simulate};

/// The cells of a simulated record, as `simulate --out x.csv` writes them (ryu's shortest
/// decimals: 15–17 significant digits).
fn cells(csv: &[u8]) -> Vec<&[u8]> {
    csv.split(|&b| b == b'\n')
        .skip(1)
        .flat_map(|l| l.split(|&b| b == b','))
        .filter(|c| !c.is_empty())
        .collect()
}

fn record(seconds: f64) -> Vec<u8> {
    let cfg = SimConfig {
        fs_hz: 20_000.0,
        samples: (20_000.0 * seconds) as u64,
        snr_db: Some(20.0),
        ..SimConfig::table2()
    };
    let drive = cyclomon::drive::DriveGeometry::fca25g29();
    let rec = Recording::from(simulate(&drive, &cfg).expect("simulate"));
    let mut csv = Vec::new();
    write_csv_to(&rec, &mut csv).expect("csv");
    csv
}

fn parser(c: &mut Criterion) {
    let csv = record(1.0);
    let cells = cells(&csv);
    let mut group = c.benchmark_group("parse_number");
    group.throughput(Throughput::Elements(cells.len() as u64));
    group.bench_function("fast_float2", |b| {
        b.iter(|| {
            cells
                .iter()
                .map(|c| parse_number(black_box(c)).unwrap_or(0.0))
                .sum::<f64>()
        })
    });
    group.bench_function("hand_written_before", |b| {
        b.iter(|| {
            cells
                .iter()
                .map(|c| reference_parse_number(black_box(c)).unwrap_or(0.0))
                .sum::<f64>()
        })
    });
    group.bench_function("std_str_parse", |b| {
        b.iter(|| {
            cells
                .iter()
                .map(|c| {
                    std::str::from_utf8(black_box(c))
                        .ok()
                        .and_then(|s| s.parse::<f64>().ok())
                        .unwrap_or(0.0)
                })
                .sum::<f64>()
        })
    });
    group.finish();
}

fn whole_csv(c: &mut Criterion) {
    let csv = record(10.0);
    let mut group = c.benchmark_group("parse_csv");
    group.throughput(Throughput::Bytes(csv.len() as u64));
    group.sample_size(10);
    group.bench_function("10s_20kHz", |b| {
        b.iter(|| parse_csv(black_box(&csv), Path::new("bench.csv"), None).expect("parse"))
    });
    group.finish();
}

criterion_group!(benches, parser, whole_csv);
criterion_main!(benches);
