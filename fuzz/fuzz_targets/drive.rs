//! The drive-file parser and validator on arbitrary text.
#![no_main]

#[path = "bound.rs"]
mod bound;

use std::path::Path;

use cyclomon::drive::DriveGeometry;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = DriveGeometry::from_toml_str(text, Path::new("fuzz-drive.toml"));
    }
});
