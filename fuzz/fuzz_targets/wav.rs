//! The WAV reader on arbitrary bytes, with the channel map the file names (or, if the
//! first byte is odd, one of a few `--channels` maps picked by the second byte).
#![no_main]

#[path = "bound.rs"]
mod bound;

use std::path::Path;

use cyclomon::io::read::parse_wav;
use libfuzzer_sys::fuzz_target;

const MAPS: [&[&str]; 5] = [
    &["accel"],
    &["accel", "angle"],
    &["accel", "angle", "torque"],
    &["accel_a", "accel_b", "tacho"],
    &["-", "accel", "torque"],
];

fuzz_target!(|data: &[u8]| {
    let (map, bytes): (Option<Vec<String>>, &[u8]) = match data {
        [a, b, rest @ ..] if a & 1 == 1 => (
            Some(
                MAPS[usize::from(*b) % MAPS.len()]
                    .iter()
                    .map(|s| s.to_string())
                    .collect(),
            ),
            rest,
        ),
        _ => (None, data),
    };
    if let Ok(rec) = parse_wav(bytes, Path::new("fuzz.wav"), map.as_deref()) {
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
