//! The MAT-file reader on arbitrary bytes: the variables by their default names (or the
//! single vector), the rate from the file; if the first byte is odd, one of a few column
//! maps picked by the second byte and a fixed `--fs`. A compressed variable may inflate to
//! at most 16 MiB here (the reader's own bound is 2 GiB; the fuzz allocator's is 64 MiB).
#![no_main]

#[path = "bound.rs"]
mod bound;

use std::path::Path;

use cyclomon::io::layout::CsvLayout;
use cyclomon::io::mat::parse_mat_limited;
use libfuzzer_sys::fuzz_target;

const MAPS: [&[&str]; 4] = [
    &["accel=x"],
    &["accel=Data1:g", "angle=Enc:counts:4096"],
    &["accel=accel_m_s2", "time=t:ms"],
    &["accel=vib:mV", "torque=torque_nm"],
];

fuzz_target!(|data: &[u8]| {
    let (layout, fs, bytes) = match data {
        [a, b, rest @ ..] if a & 1 == 1 => (
            CsvLayout {
                columns: MAPS[usize::from(*b) % MAPS.len()]
                    .iter()
                    .map(|s| s.parse().expect("a valid map"))
                    .collect(),
                sensitivity_mv_per_g: Some(100.0),
                ..CsvLayout::default()
            },
            Some(1000.0),
            rest,
        ),
        _ => (CsvLayout::default(), None, data),
    };
    if let Ok(rec) = parse_mat_limited(bytes, Path::new("fuzz.mat"), fs, &layout, 16 << 20) {
        assert!(rec.sample_rate_hz.is_finite() && (1.0..=10e6).contains(&rec.sample_rate_hz));
        assert!(!rec.accel.is_empty() && rec.len() > 0);
        assert!(rec.accel.iter().all(|c| c.values.len() == rec.len()));
        assert!(
            rec.accel
                .iter()
                .all(|c| c.values.iter().all(|v| v.is_finite()))
        );
    }
});
