//! Cost of reading a CSV recording: the number parser alone (`io::read::parse_number`,
//! fast-float2, against the standard library's and the hand-written parser cyclomon had
//! before), and the whole CSV parse of an in-memory record (header, cells, columns, time
//! check), as `cyclomon analyze` pays it for the 60 s, 20 kHz record of docs/operations.md.
//!
//! `cargo bench --bench csv -- --warm-up-time 1 --measurement-time 3`

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use cyclomon::io::read::{parse_csv, parse_number};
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

/// The parser cyclomon had before fast-float2 (Clinger's fast path, else the standard
/// library), kept here as the reference the figures compare with.
fn hand_written(s: &[u8]) -> Option<f64> {
    const POW10: [f64; 23] = [
        1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
        1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
    ];
    let (neg, mut i) = match s.first() {
        Some(b'-') => (true, 1),
        Some(b'+') => (false, 1),
        _ => (false, 0),
    };
    let n = s.len();
    let (mut m, mut digits, mut exp, mut any) = (0u64, 0u32, 0i32, false);
    while i < n && s[i].is_ascii_digit() {
        any = true;
        if digits < 19 {
            m = m * 10 + u64::from(s[i] - b'0');
            if m != 0 {
                digits += 1;
            }
        } else {
            exp += 1;
        }
        i += 1;
    }
    if i < n && s[i] == b'.' {
        i += 1;
        while i < n && s[i].is_ascii_digit() {
            any = true;
            if digits < 19 {
                m = m * 10 + u64::from(s[i] - b'0');
                if m != 0 {
                    digits += 1;
                }
                exp -= 1;
            }
            i += 1;
        }
    }
    if !any {
        return std::str::from_utf8(s).ok()?.parse().ok();
    }
    if i < n && (s[i] == b'e' || s[i] == b'E') {
        i += 1;
        let eneg = match s.get(i) {
            Some(b'-') => {
                i += 1;
                true
            }
            Some(b'+') => {
                i += 1;
                false
            }
            _ => false,
        };
        let (mut e, start) = (0i32, i);
        while i < n && s[i].is_ascii_digit() {
            e = e.saturating_mul(10).saturating_add(i32::from(s[i] - b'0'));
            i += 1;
        }
        if i == start {
            return None;
        }
        exp = exp.saturating_add(if eneg { -e } else { e });
    }
    if i != n {
        return None;
    }
    let v = if m == 0 {
        0.0
    } else if (-22..=22).contains(&exp) {
        if exp >= 0 {
            m as f64 * POW10[exp as usize]
        } else {
            m as f64 / POW10[(-exp) as usize]
        }
    } else {
        return std::str::from_utf8(s).ok()?.parse().ok();
    };
    Some(if neg { -v } else { v })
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
                .map(|c| hand_written(black_box(c)).unwrap_or(0.0))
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
