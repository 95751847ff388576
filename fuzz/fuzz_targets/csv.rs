//! The CSV reader on arbitrary bytes (sample rate from `time_s`).
#![no_main]

#[path = "bound.rs"]
mod bound;

use std::path::Path;

use cyclomon::io::read::parse_csv;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(rec) = parse_csv(data, Path::new("fuzz.csv"), None) {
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
