//! The alarm-acknowledgement parser: the first byte picks the encoding, the rest is the
//! payload.
#![no_main]

#[path = "bound.rs"]
mod bound;

use cyclomon::service::daemon::parse_ack;
use libfuzzer_sys::fuzz_target;

const ENCODINGS: [&str; 4] = [
    "application/protobuf;cyclomon.v1.Acknowledgement",
    "application/json",
    "text/json",
    "application/protobuf;cyclomon.v1.SampleBatch",
];

fuzz_target!(|data: &[u8]| {
    let Some((&first, payload)) = data.split_first() else {
        return;
    };
    let encoding = ENCODINGS[usize::from(first) % ENCODINGS.len()];
    let _ = parse_ack(encoding, payload);
});
